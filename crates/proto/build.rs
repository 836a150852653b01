//! Compiles `proto/rackfocus/v1/*.proto` with protox, a pure-Rust protobuf compiler (these
//! machines have no `protoc`), and generates the messages and the tonic client and server.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    let file = root.join("rackfocus/v1/farm.proto");
    println!("cargo:rerun-if-changed={}", file.display());
    let fds = protox::compile([&file], [&root])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    // The descriptor set is kept so a test can compare it with a fresh compile.
    std::fs::write(
        out.join("farm_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        .bytes(".rackfocus.v1.UnitResult")
        .bytes(".rackfocus.v1.Chunk")
        .compile_fds(fds)?;
    Ok(())
}
