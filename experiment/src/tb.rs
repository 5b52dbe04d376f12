//! TensorBoard scalars without TensorFlow: an event file is a sequence of TFRecords
//! (length, masked CRC-32C of the length, the bytes, masked CRC-32C of the bytes), each an
//! `Event` protocol buffer (tensorflow/core/util/event.proto): wall_time = 1 (double),
//! step = 2 (int64), file_version = 3 (string), summary = 5 (Summary: repeated Value = 1;
//! Value: tag = 1 (string), simple_value = 2 (float)). Written by hand, a few dozen lines.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A reflected CRC-32 with the given (reflected) polynomial, initial value and final XOR all
/// ones: CRC-32C for TFRecord here, the IEEE CRC-32 for PNG chunks (`plot.rs`).
pub fn crc32_reflected(poly: u32, bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ poly
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), as TFRecord uses.
pub fn crc32c(bytes: &[u8]) -> u32 {
    crc32_reflected(0x82F6_3B78, bytes)
}

/// TFRecord's masked CRC: rotate right by 15 and add a constant.
fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn bytes_field(field: u32, data: &[u8], out: &mut Vec<u8>) {
    varint(((field << 3) | 2) as u64, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = Vec::new();
    e.push(0x09); // field 1, 64-bit
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10); // field 2, varint
    varint(step as u64, &mut e);
    body(&mut e);
    e
}

/// One event file under a log directory.
pub struct EventWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<seconds>.tenon` and writes the version record.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(format!("events.out.tfevents.{}.tenon", now() as u64));
        let mut w = Self {
            file: std::io::BufWriter::new(std::fs::File::create(&path)?),
            path,
        };
        let e = event(now(), 0, |e| bytes_field(3, b"brain.Event:2", e));
        w.record(&e)?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.file.write_all(&len)?;
        self.file.write_all(&masked(crc32c(&len)).to_le_bytes())?;
        self.file.write_all(data)?;
        self.file.write_all(&masked(crc32c(data)).to_le_bytes())
    }

    /// One scalar at `step`.
    pub fn scalar(&mut self, tag: &str, step: i64, value: f64) -> std::io::Result<()> {
        let mut v = Vec::new();
        bytes_field(1, tag.as_bytes(), &mut v);
        v.push(0x15); // field 2, 32-bit
        v.extend_from_slice(&(value as f32).to_le_bytes());
        let mut summary = Vec::new();
        bytes_field(1, &v, &mut summary);
        let e = event(now(), step, |e| bytes_field(5, &summary, e));
        self.record(&e)
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    /// Reads the records back with their CRCs and finds the scalar's tag and value.
    #[test]
    fn event_files_are_valid_tfrecords() {
        let dir = std::env::temp_dir().join(format!("tenon-tb-{}", std::process::id()));
        let mut w = EventWriter::create(&dir).expect("create");
        w.scalar("search-1mm/reward", 7, 0.25).expect("scalar");
        w.flush().expect("flush");
        let bytes = std::fs::read(w.path()).expect("read");
        let mut at = 0;
        let mut records = Vec::new();
        while at < bytes.len() {
            let len_bytes = &bytes[at..at + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().expect("8")) as usize;
            let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().expect("4"));
            assert_eq!(crc, masked(crc32c(len_bytes)));
            let data = &bytes[at + 12..at + 12 + len];
            let dcrc =
                u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().expect("4"));
            assert_eq!(dcrc, masked(crc32c(data)));
            records.push(data.to_vec());
            at += 16 + len;
        }
        assert_eq!(records.len(), 2);
        assert!(records[0].windows(13).any(|w| w == b"brain.Event:2"));
        let r = &records[1];
        assert!(r.windows(17).any(|w| w == b"search-1mm/reward"));
        assert!(r.windows(5).any(|w| w == [0x15, 0, 0, 0x80, 0x3e])); // 0.25f32
        assert!(r.windows(2).any(|w| w == [0x10, 7])); // step 7
        let _ = std::fs::remove_dir_all(&dir);
    }
}
