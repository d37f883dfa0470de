"""Generated protobuf and gRPC stubs of the payload-mpc service, kept under the client package so they never clash with another ``payload_mpc``."""
