//! tenon's robot protocol over UDP (docs/robot-udp.md). [`wire`] is the byte layout a
//! controller-side program implements: fixed-size little-endian messages with a magic, a
//! version, a session, a sequence number and a CRC-32. The bridge (a `protocol::Robot` over
//! UDP) and the controller emulator build on it; `protocol` stays free of I/O policy.
//!
//! Invariant: decoding never panics, whatever the bytes; every refusal names its reason
//! ([`wire::Reject::reason`]) so that receivers count them.

pub mod client;
pub mod crc;
pub mod emulator;
pub mod wire;

/// Whether a socket read ended on its timeout (`WouldBlock` or `TimedOut`, by platform).
pub(crate) fn timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}
