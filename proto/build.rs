//! Compiles `aorta/v1/*.proto` with protox (pure Rust, no protoc binary) and generates the prost
//! types plus the encoded FileDescriptorSet used as MCAP / Foxglove schemas.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "aorta/v1/common.proto",
        "aorta/v1/robot.proto",
        "aorta/v1/ultrasound.proto",
        "aorta/v1/planner.proto",
        "aorta/v1/safety.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={f}");
    }
    let fds = protox::compile(files, ["."])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("aorta_descriptor.bin"), prost::Message::encode_to_vec(&fds))?;
    prost_build::Config::new().enable_type_names().compile_fds(fds)?;
    Ok(())
}
