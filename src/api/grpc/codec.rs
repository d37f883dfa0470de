//! The protobuf codec of the generated service: prost's, except that a message that does not decode is `INVALID_ARGUMENT`.
//!
//! tonic-prost answers bytes that are not a valid message with `INTERNAL`, which tells a client
//! that the server failed, when it was the request that was malformed. Every other behaviour
//! (encoding, buffers) is prost's codec unchanged.

use std::marker::PhantomData;

use prost::Message;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic::{Code, Status};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

/// [`ProstCodec`] with decode errors as `INVALID_ARGUMENT` (named in `build.rs` as the
/// generated code's codec).
#[derive(Debug, Clone)]
pub struct ProtobufCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for ProtobufCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for ProtobufCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = ProtobufDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::default().encoder()
    }

    fn decoder(&mut self) -> Self::Decoder {
        ProtobufDecoder(ProstCodec::<T, U>::default().decoder())
    }
}

/// [`ProstDecoder`], with a message that does not decode refused as `INVALID_ARGUMENT`.
#[derive(Debug, Clone)]
pub struct ProtobufDecoder<U>(ProstDecoder<U>);

impl<U: Message + Default> Decoder for ProtobufDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0.decode(buf).map_err(|s| {
            if s.code() == Code::Internal {
                Status::invalid_argument(format!("the message is not valid protobuf for this call: {}", s.message()))
            } else {
                s
            }
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}
