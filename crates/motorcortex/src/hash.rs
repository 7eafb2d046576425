//! Type hashes: every framed message starts with the 32-bit hash of its definition.

pub use crate::hash_algo::{message_hashes, strip_proto_source, type_hash_of_definition};

/// A message that can be framed on the Motorcortex wire.
pub trait TypeHash {
    const TYPE_HASH: u32;
    const TYPE_NAME: &'static str;
}

include!(concat!(env!("OUT_DIR"), "/type_hashes.rs"));

/// The proto source the hashes were computed from, for tests and tools.
pub const PROTO_SOURCE: &str = include_str!("../proto/motorcortex.proto");
/// The motion_spec source.
pub const MOTION_PROTO_SOURCE: &str = include_str!("../proto/motion_spec.proto");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb;

    /// Values from the controller vendor's `motorcortex_hash.json` (motorcortex-python 1.2.1).
    const VENDOR: &[(&str, u32)] = &[
        ("ParameterOffset", 0x37d97249),
        ("Error", 0xcb54b842),
        ("ErrorList", 0xa63be891),
        ("ParameterInfo", 0x52f7c2b8),
        ("GroupParameterInfo", 0x1d5d6a0a),
        ("Header", 0x52e24278),
        ("GroupMsg", 0xfe8efea8),
        ("StatusMsg", 0xb2b3b41b),
        ("LoginMsg", 0x0630d225),
        ("GetSessionTokenMsg", 0x4ff6b6f7),
        ("SessionTokenMsg", 0x7c3e91ab),
        ("GetSubCookieMsg", 0x5505c0b0),
        ("SubCookieMsg", 0x90ff084b),
        ("RestoreSessionMsg", 0x8aef888a),
        ("LogoutMsg", 0xd796dcd5),
        ("GetParameterTreeMsg", 0x61d73753),
        ("ParameterTreeMsg", 0xd31979bf),
        ("GetParameterTreeHashMsg", 0x01711b24),
        ("ParameterTreeHashMsg", 0xc8cef26b),
        ("GetParameterTreeCompressedMsg", 0x2347001b),
        ("CompressedParameterTreeMsg", 0x769fb6e8),
        ("CreateGroupMsg", 0x9eab1b83),
        ("GroupStatusMsg", 0x67aafaff),
        ("RemoveGroupMsg", 0x7614c1ac),
        ("GetParameterMsg", 0x985f2c2f),
        ("ParameterMsg", 0x5815f142),
        ("GetParameterListMsg", 0x520608a5),
        ("ParameterListMsg", 0xadd954d9),
        ("SetParameterMsg", 0xa78d07b6),
        ("SetParameterListMsg", 0xe1bd5231),
        ("OverwriteParameterMsg", 0x98505467),
        ("ReleaseParameterMsg", 0xbb43acc2),
        ("SaveMsg", 0xc965b56a),
        ("LoadMsg", 0xf173d6cc),
    ];

    #[test]
    fn every_message_hash_matches_the_vendor_table() {
        let computed = message_hashes(PROTO_SOURCE);
        for (name, want) in VENDOR {
            let got = computed
                .iter()
                .find(|(n, _)| n == name)
                .unwrap_or_else(|| panic!("{name} missing from our proto"))
                .1;
            assert_eq!(got, *want, "{name}: computed {got:#010x}, vendor {want:#010x}");
        }
    }

    /// From the vendor's `robot_control/motionSL_hash.json` (robot-control-python 3.2.1).
    const VENDOR_MOTION: &[(&str, u32)] = &[
        ("VelAndAccConstraintValues", 0xbf637b63),
        ("MotionConstraint", 0xdcb56232),
        ("WayPointConstraint", 0x175e101a),
        ("CartPose6", 0xc42bec47),
        ("JointPositions", 0x808c28d8),
        ("CartWaypoint", 0xf3a0bec7),
        ("JointWaypoint", 0x02da950c),
        ("MoveC", 0xc0be79e3),
        ("MoveL", 0xf51fd6c1),
        ("ComposedCartMove", 0x4862a4b3),
        ("MoveJ", 0xc06a3050),
        ("Set", 0xdb712696),
        ("SetInt", 0x0208cfb0),
        ("SetDouble", 0x8d57d359),
        ("Wait", 0xe6915ae9),
        ("WaitInt", 0x7183f421),
        ("MotionCommand", 0x8790590b),
        ("MotionProgram", 0x5ba34516),
        ("CartToJointList", 0x146a3750),
        ("JointToCartList", 0x2f122502),
    ];

    #[test]
    fn motion_spec_hashes_match_the_vendor_table() {
        let computed = message_hashes(MOTION_PROTO_SOURCE);
        for (name, want) in VENDOR_MOTION {
            let got = computed
                .iter()
                .find(|(n, _)| n == name)
                .unwrap_or_else(|| panic!("{name} missing"))
                .1;
            assert_eq!(got, *want, "{name}: computed {got:#010x}, vendor {want:#010x}");
        }
        assert_eq!(crate::motion::MotionProgram::TYPE_HASH, 0x5ba34516);
    }

    /// CartMove's definition nests a oneof and carries a nanopb option; with both in the text,
    /// braces included, the algorithm gives the vendor's value too.
    #[test]
    fn nested_braces_and_options_are_part_of_the_text() {
        let src = "message CartMove {\n  option (nanopb_msgopt).submsg_callback = true;\n  oneof Command {\n    MoveL movel = 1;\n    MoveC movec = 2;\n  }\n}\n";
        assert_eq!(message_hashes(src), vec![("CartMove".to_string(), 0xcbcebde6)]);
    }

    #[test]
    fn baked_in_constants_agree_with_the_table() {
        assert_eq!(pb::LoginMsg::TYPE_HASH, 0x0630d225);
        assert_eq!(pb::StatusMsg::TYPE_HASH, 0xb2b3b41b);
        assert_eq!(pb::CreateGroupMsg::TYPE_HASH, 0x9eab1b83);
        assert_eq!(pb::SetParameterMsg::TYPE_HASH, 0xa78d07b6);
        assert_eq!(pb::GetParameterTreeCompressedMsg::TYPE_HASH, 0x2347001b);
    }

    #[test]
    fn hash_ignores_comments_and_whitespace() {
        let a = type_hash_of_definition("LogoutMsg{optionalHeaderheader=1;}");
        let b =
            message_hashes("// x\nmessage LogoutMsg {\n  optional Header header = 1; /* y */\n}\n");
        assert_eq!(b, vec![("LogoutMsg".to_string(), a)]);
        assert_eq!(a, 0xd796dcd5);
    }

    /// When the vendor package is installed (deploy/setup-venv.sh), compare with its file too.
    #[test]
    fn matches_installed_vendor_table_when_present() {
        let Some(path) = vendor_hash_file() else {
            eprintln!(
                "NOTE: vendor motorcortex_hash.json not found; compared with the embedded table only"
            );
            return;
        };
        let text = std::fs::read_to_string(&path).expect("read vendor table");
        let table: Vec<serde_json::Value> =
            serde_json::from_str(&text).expect("parse vendor table");
        let computed = message_hashes(PROTO_SOURCE);
        let mut checked = 0;
        for entry in table {
            let name = entry["type"].as_str().unwrap().trim_start_matches("motorcortex.");
            let want =
                u32::from_str_radix(entry["hash"].as_str().unwrap().trim_start_matches("0x"), 16)
                    .unwrap();
            if let Some((_, got)) = computed.iter().find(|(n, _)| n == name) {
                assert_eq!(*got, want, "{name} vs {}", path.display());
                checked += 1;
            }
        }
        assert!(checked >= VENDOR.len(), "only {checked} messages compared");
    }

    #[test]
    fn matches_installed_motion_table_when_present() {
        let Some(path) =
            vendor_hash_file().map(|p| p.with_file_name("../robot_control/motionSL_hash.json"))
        else {
            eprintln!(
                "NOTE: vendor motionSL_hash.json not found; compared with the embedded table only"
            );
            return;
        };
        let Ok(text) = std::fs::read_to_string(&path) else {
            eprintln!(
                "NOTE: {} not readable; compared with the embedded table only",
                path.display()
            );
            return;
        };
        let table: Vec<serde_json::Value> =
            serde_json::from_str(&text).expect("parse vendor table");
        let computed = message_hashes(MOTION_PROTO_SOURCE);
        let mut checked = 0;
        for entry in table {
            let name = entry["type"].as_str().unwrap().trim_start_matches("motion_spec.");
            let want =
                u32::from_str_radix(entry["hash"].as_str().unwrap().trim_start_matches("0x"), 16)
                    .unwrap();
            // CartMove's nanopb option is not restated (see motion_spec.proto).
            if name == "CartMove" {
                continue;
            }
            if let Some((_, got)) = computed.iter().find(|(n, _)| n == name) {
                assert_eq!(*got, want, "{name} vs {}", path.display());
                checked += 1;
            }
        }
        assert!(checked >= VENDOR_MOTION.len(), "only {checked} motion messages compared");
    }

    fn vendor_hash_file() -> Option<std::path::PathBuf> {
        let venv = std::env::var_os("MOTORCORTEX_VENV")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| {
                std::path::PathBuf::from(concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../../deploy/.venv-motorcortex"
                ))
            });
        let lib = venv.join("lib");
        for entry in std::fs::read_dir(lib).ok()? {
            let p = entry.ok()?.path().join("site-packages/motorcortex/motorcortex_hash.json");
            if p.exists() {
                return Some(p);
            }
        }
        None
    }
}
