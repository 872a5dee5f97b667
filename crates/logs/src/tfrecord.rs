//! TFRecord framing: `u64 LE length`, `u32 masked CRC-32C(length bytes)`, payload,
//! `u32 masked CRC-32C(payload)`; mask = `((crc >> 15) | (crc << 17)) + 0xa282ead8`.
//!
//! The reader streams one record at a time (memory bounded by the largest record) and caps every
//! length prefix against the bytes left in the file before allocating.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use crate::error::LogError;

const MASK_DELTA: u32 = 0xa282_ead8;

/// The TFRecord CRC mask applied to CRC-32C (Castagnoli) values.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// Frames `payload` as one TFRecord record (used by tests and tools that write TFRecords).
pub fn frame_record(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 16);
    let len = (payload.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc32c(payload).to_le_bytes());
    out
}

/// What went wrong with one record.
#[derive(Debug)]
pub enum RecordError {
    /// The framing is broken (truncated header, bad length CRC, length past the end): later records
    /// cannot be found, so reading stops.
    Fatal(LogError),
    /// The framing is intact but the payload CRC is wrong: this record is skipped, later ones are read.
    Skip(LogError),
}

/// Streams the records of one TFRecord file (or any reader of known length).
pub struct TfRecordReader<R = BufReader<File>> {
    path: PathBuf,
    reader: R,
    remaining: u64,
    index: usize,
    done: bool,
}

impl TfRecordReader {
    /// Opens a file.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        let file = File::open(path).map_err(|e| LogError::io(path, e))?;
        let remaining = file.metadata().map_err(|e| LogError::io(path, e))?.len();
        Ok(Self::from_reader(path, BufReader::new(file), remaining))
    }
}

impl<R: Read> TfRecordReader<R> {
    /// Reads records from `reader`, which holds `len` bytes; `path` names the source in errors.
    pub fn from_reader(path: &Path, reader: R, len: u64) -> Self {
        Self { path: path.to_path_buf(), reader, remaining: len, index: 0, done: false }
    }

    fn read_exact(&mut self, buf: &mut [u8], field: &str) -> Result<(), LogError> {
        self.reader.read_exact(buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                LogError::invalid(&self.path, format!("record {}", self.index), field, "file ends inside the record (truncated)")
            } else {
                LogError::io(&self.path, e)
            }
        })?;
        self.remaining = self.remaining.saturating_sub(buf.len() as u64);
        Ok(())
    }

    fn next_record(&mut self) -> Result<Vec<u8>, RecordError> {
        let rec = format!("record {}", self.index);
        let mut header = [0u8; 12];
        self.read_exact(&mut header, "length").map_err(RecordError::Fatal)?;
        let len_bytes: [u8; 8] =
            header[..8].try_into().map_err(|_| RecordError::Fatal(LogError::invalid(&self.path, &rec, "length", "short")))?;
        let crc_bytes: [u8; 4] =
            header[8..].try_into().map_err(|_| RecordError::Fatal(LogError::invalid(&self.path, &rec, "length crc", "short")))?;
        let want = u32::from_le_bytes(crc_bytes);
        let got = masked_crc32c(&len_bytes);
        if want != got {
            return Err(RecordError::Fatal(LogError::invalid(
                &self.path,
                rec,
                "length crc",
                format!("masked CRC-32C of the length is {got:#010x}, the file says {want:#010x}"),
            )));
        }
        let len = u64::from_le_bytes(len_bytes);
        // Cap the length prefix against what is left before allocating anything.
        if len.saturating_add(4) > self.remaining {
            return Err(RecordError::Fatal(LogError::invalid(
                &self.path,
                rec,
                "length",
                format!("{len} payload bytes + 4 CRC bytes announced, only {} left in the file (truncated)", self.remaining),
            )));
        }
        let mut payload = vec![0u8; len as usize];
        self.read_exact(&mut payload, "payload").map_err(RecordError::Fatal)?;
        let mut crc = [0u8; 4];
        self.read_exact(&mut crc, "payload crc").map_err(RecordError::Fatal)?;
        let want = u32::from_le_bytes(crc);
        let got = masked_crc32c(&payload);
        if want != got {
            return Err(RecordError::Skip(LogError::invalid(
                &self.path,
                rec,
                "payload crc",
                format!("masked CRC-32C of the payload is {got:#010x}, the file says {want:#010x}"),
            )));
        }
        Ok(payload)
    }
}

impl<R: Read> Iterator for TfRecordReader<R> {
    /// `(record index, payload or error)`.
    type Item = (usize, Result<Vec<u8>, RecordError>);

    fn next(&mut self) -> Option<Self::Item> {
        if self.done || self.remaining == 0 {
            return None;
        }
        let index = self.index;
        let r = self.next_record();
        if matches!(r, Err(RecordError::Fatal(_))) {
            self.done = true;
        }
        self.index += 1;
        Some((index, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_value() {
        // CRC-32C("123456789") = 0xE3069283 (the Castagnoli check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        let m = masked_crc32c(b"123456789");
        assert_eq!(m, 0xE306_9283u32.rotate_right(15).wrapping_add(MASK_DELTA));
    }

    #[test]
    fn frames_round_trip() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("x.tfrecord");
        let mut bytes = frame_record(b"hello");
        bytes.extend(frame_record(b""));
        bytes.extend(frame_record(&[7u8; 1000]));
        std::fs::write(&p, &bytes).expect("write");
        let recs: Vec<_> = TfRecordReader::open(&p).expect("open").map(|(_, r)| r.expect("record")).collect();
        assert_eq!(recs, vec![b"hello".to_vec(), vec![], vec![7u8; 1000]]);
    }
}
