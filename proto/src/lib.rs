//! The aorta wire protocol.
//!
//! * [`v1`] — prost types generated from `proto/aorta/v1/*.proto` (package `aorta.v1`) at build
//!   time with protox, so no `protoc` binary is needed.
//! * [`FILE_DESCRIPTOR_SET`] — the encoded `FileDescriptorSet` of those files, embedded as the
//!   MCAP / Foxglove schema of every channel.
//! * [`calendar`] — civil dates (UTC) from Unix days and nanoseconds, without a clock.
//! * [`defaults`] — values several services must agree on (the scanning impedance).
//! * [`geometry`] — wire poses and vectors as nalgebra types, both ways.
//! * [`keys`] — the only place key expressions are spelled out (DESIGN §4).
//! * [`validate`] — [`Validate`] for every message; [`decode`] is what every subscriber uses, so
//!   nothing malformed reaches a controller.

pub mod calendar;
pub mod defaults;
pub mod geometry;
pub mod json;
pub mod keys;
pub mod samples;
pub mod validate;

/// Generated protobuf types, package `aorta.v1`.
#[allow(missing_docs, clippy::all)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/aorta.v1.rs"));
}

pub use keys::{KeyError, KeySpace, Topic};
pub use validate::{Validate, ValidationError};

/// Encoded `google.protobuf.FileDescriptorSet` of every `.proto` file in package `aorta.v1`.
pub static FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/aorta_descriptor.bin"));

/// Largest encoded message any decoder accepts (a 2048×2048 frame is 4 MiB; this leaves room).
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// Why bytes off the wire were not accepted as a message.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The payload is larger than [`MAX_MESSAGE_BYTES`].
    #[error("{type_name}: payload of {len} bytes exceeds the limit of {MAX_MESSAGE_BYTES} bytes")]
    TooLarge {
        /// Message type name.
        type_name: &'static str,
        /// Payload size in bytes.
        len: usize,
    },
    /// The payload is not valid protobuf for the type.
    #[error("{type_name}: malformed protobuf: {source}")]
    Malformed {
        /// Message type name.
        type_name: &'static str,
        /// The prost error.
        source: prost::DecodeError,
    },
    /// The payload decoded but failed [`Validate`].
    #[error("{type_name}: invalid: {source}")]
    Invalid {
        /// Message type name.
        type_name: &'static str,
        /// What is wrong, naming the field.
        source: ValidationError,
    },
}

/// A message of package `aorta.v1` that the runtime can send and receive.
pub trait WireMessage: prost::Message + prost::Name + Default + Validate + Send + Sync + 'static {}

impl<T> WireMessage for T where T: prost::Message + prost::Name + Default + Validate + Send + Sync + 'static {}

/// Short protobuf name of `M` (e.g. `RobotState`), used in error messages and counters.
/// The fully qualified name for schemas is `prost::Name::full_name` (`aorta.v1.RobotState`).
pub fn message_name<M: prost::Name>() -> &'static str {
    M::NAME
}

/// Decodes and validates one message. Every subscriber in the system goes through this.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, DecodeError> {
    let type_name = message_name::<M>();
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge { type_name, len: bytes.len() });
    }
    let msg = M::decode(bytes).map_err(|source| DecodeError::Malformed { type_name, source })?;
    msg.validate().map_err(|source| DecodeError::Invalid { type_name, source })?;
    Ok(msg)
}

/// Validates and encodes one message; a publisher never sends what a subscriber would reject.
pub fn encode<M: WireMessage>(msg: &M) -> Result<Vec<u8>, ValidationError> {
    msg.validate()?;
    Ok(msg.encode_to_vec())
}
