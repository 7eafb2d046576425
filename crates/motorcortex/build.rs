//! Compiles the restated Motorcortex and motion_spec messages with prost and bakes in each
//! message's type hash.

mod hash_algo {
    include!("src/hash_algo.rs");
}

use std::fmt::Write as _;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let files = [
        ("proto/motorcortex.proto", "pb", "motorcortex"),
        ("proto/motion_spec.proto", "motion", "motion_spec"),
    ];
    println!("cargo:rerun-if-changed=src/hash_algo.rs");
    for (file, _, _) in files {
        println!("cargo:rerun-if-changed={file}");
    }
    prost_build::Config::new().compile_protos(&files.map(|f| f.0), &["proto"])?;

    let mut code = String::new();
    for (file, module, package) in files {
        let src = std::fs::read_to_string(file)?;
        for (name, hash) in hash_algo::message_hashes(&src) {
            writeln!(
                code,
                "impl crate::hash::TypeHash for crate::{module}::{name} {{\n    const TYPE_HASH: u32 = {hash:#010x};\n    const TYPE_NAME: &'static str = \"{package}.{name}\";\n}}"
            )?;
        }
    }
    std::fs::write(out.join("type_hashes.rs"), code)?;
    Ok(())
}
