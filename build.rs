//! Compiles the gRPC contract (`proto/`) with the pure-Rust `protox`, so no system `protoc` is needed.
//!
//! Writes the tonic/prost code to `OUT_DIR` and the encoded `FileDescriptorSet` beside it
//! (`payload_mpc_descriptor.bin`) for server reflection. Only with feature `server`: the core
//! (`--no-default-features`) has no transport and needs no generated code.

#[cfg(feature = "server")]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    use protox::prost::Message as _;

    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(["payload_mpc/v1/controller.proto"], ["proto"])?;
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("payload_mpc_descriptor.bin"), fds.encode_to_vec())?;
    // Prost's codec, except that a request that does not decode is INVALID_ARGUMENT, not INTERNAL.
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .codec_path("crate::api::grpc::codec::ProtobufCodec")
        .compile_fds(fds)?;
    Ok(())
}

#[cfg(not(feature = "server"))]
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
}
