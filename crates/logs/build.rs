//! Compiles `proto/actorcast.proto` with protox (pure Rust, no system `protoc`): the serialized
//! FileDescriptorSet goes into `$OUT_DIR/actorcast_descriptor.bin` (embedded in MCAP schema records)
//! and prost-build turns the same descriptors into Rust types.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/actorcast.proto");
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let fds = protox::compile(["actorcast.proto"], ["proto"])?;
    std::fs::write(out.join("actorcast_descriptor.bin"), fds.encode_to_vec())?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
