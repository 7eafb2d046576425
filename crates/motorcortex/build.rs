//! Compiles the restated Motorcortex messages with prost and bakes in each message's type hash.

mod hash_algo {
    include!("src/hash_algo.rs");
}

use std::fmt::Write as _;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let proto = "proto/motorcortex.proto";
    println!("cargo:rerun-if-changed={proto}");
    println!("cargo:rerun-if-changed=src/hash_algo.rs");
    prost_build::Config::new().compile_protos(&[proto], &["proto"])?;

    let src = std::fs::read_to_string(proto)?;
    let mut code = String::new();
    for (name, hash) in hash_algo::message_hashes(&src) {
        writeln!(
            code,
            "impl crate::hash::TypeHash for crate::pb::{name} {{\n    const TYPE_HASH: u32 = {hash:#010x};\n    const TYPE_NAME: &'static str = \"motorcortex.{name}\";\n}}"
        )?;
    }
    std::fs::write(out.join("type_hashes.rs"), code)?;
    Ok(())
}
