//! Generates the painter.v1 gRPC code and the descriptor set that server reflection serves.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    println!("cargo:rerun-if-changed=painter");
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("painter_descriptor.bin"))
        .compile_protos(&["painter/v1/robot_agent.proto"], &["."])?;
    Ok(())
}
