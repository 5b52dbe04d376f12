//! The one binary codec of tenon's messages: bincode 2.0.1's serde API in its standard
//! configuration (little-endian, variable-length integers), with a size limit on every decode
//! of untrusted bytes. Everything that encodes or decodes a wire message goes through here, so
//! the format can be swapped (postcard is the advisory's suggested replacement) in one place.
//! Messages for any subscriber (metrics) are JSON instead: see [`to_json`] and [`from_json`].

use serde::Serialize;
use serde::de::DeserializeOwned;

/// The largest message tenon decodes: 16 MiB (a 40-step chunk is a few kB, the default
/// network's weights about 21 kB).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("message is {len} bytes, over the {limit}-byte limit")]
    TooLarge { len: usize, limit: usize },
    #[error("cannot encode: {0}")]
    Encode(String),
    #[error("cannot decode: {0}")]
    Decode(String),
    #[error("{unused} bytes left over after the message")]
    TrailingBytes { unused: usize },
    #[error("invalid JSON: {0}")]
    Json(String),
}

fn config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_MESSAGE_BYTES>,
> {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes a message.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    let bytes = bincode::serde::encode_to_vec(value, config())
        .map_err(|e| CodecError::Encode(e.to_string()))?;
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge {
            len: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    Ok(bytes)
}

/// Decodes a whole message from untrusted bytes: oversize input, truncation, garbage and
/// trailing bytes are errors, never a panic; allocations are bounded by the limit.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    decode_within(bytes, MAX_MESSAGE_BYTES, config())
}

/// The one whole-input, size-limited decode behind [`decode`] and [`decode_file`].
fn decode_within<T: DeserializeOwned, C: bincode::config::Config>(
    bytes: &[u8],
    limit: usize,
    config: C,
) -> Result<T, CodecError> {
    if bytes.len() > limit {
        return Err(CodecError::TooLarge {
            len: bytes.len(),
            limit,
        });
    }
    let (value, used) = bincode::serde::decode_from_slice(bytes, config)
        .map_err(|e| CodecError::Decode(e.to_string()))?;
    if used != bytes.len() {
        return Err(CodecError::TrailingBytes {
            unused: bytes.len() - used,
        });
    }
    Ok(value)
}

/// The largest state file tenon reads back (checkpoints): 1 GiB.
pub const MAX_FILE_BYTES: usize = 1 << 30;

fn file_config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<MAX_FILE_BYTES>,
> {
    bincode::config::standard().with_limit::<MAX_FILE_BYTES>()
}

/// Encodes a state file (a checkpoint): the message format with a 1 GiB limit.
pub fn encode_file<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, file_config())
        .map_err(|e| CodecError::Encode(e.to_string()))
}

/// Decodes a whole state file; like [`decode`] with the file limit.
pub fn decode_file<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    decode_within(bytes, MAX_FILE_BYTES, file_config())
}

/// Encodes a message for any subscriber (metrics) as JSON.
pub fn to_json<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    serde_json::to_vec(value).map_err(|e| CodecError::Json(e.to_string()))
}

/// Decodes a JSON message from untrusted bytes.
pub fn from_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge {
            len: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    serde_json::from_slice(bytes).map_err(|e| CodecError::Json(e.to_string()))
}
