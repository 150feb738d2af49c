//! A TensorBoard event-file writer: scalars only, written by hand (the
//! format is small: TFRecord framing with masked CRC-32C around `Event`
//! protobufs), so no protobuf or TensorFlow dependency is needed.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::{Context, Result};

/// CRC-32C (Castagnoli), bitwise-reflected, table-driven.
fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0x82F6_3B78 ^ (c >> 1) } else { c >> 1 };
            }
            *e = c;
        }
        t
    });
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

/// TFRecord's masked CRC.
fn masked(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn len_field(tag: u8, bytes: &[u8], out: &mut Vec<u8>) {
    out.push(tag);
    varint(bytes.len() as u64, out);
    out.extend_from_slice(bytes);
}

/// Writes `events.out.tfevents.*` that TensorBoard reads.
pub struct EventWriter {
    w: BufWriter<File>,
}

impl EventWriter {
    /// Creates a new event file in `dir`.
    pub fn create(dir: &Path) -> Result<Self> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let path = dir.join(format!("events.out.tfevents.{now}.slamdoom"));
        let f = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut me = Self { w: BufWriter::new(f) };
        let mut ev = Vec::new();
        ev.push(0x09);
        ev.extend(wall_time().to_le_bytes());
        len_field(0x1a, b"brain.Event:2", &mut ev);
        me.record(&ev)?;
        Ok(me)
    }

    fn record(&mut self, data: &[u8]) -> Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.w.write_all(&len)?;
        self.w.write_all(&masked(&len).to_le_bytes())?;
        self.w.write_all(data)?;
        self.w.write_all(&masked(data).to_le_bytes())?;
        Ok(())
    }

    /// Appends one scalar (`tag` at `step`).
    pub fn scalar(&mut self, tag: &str, step: u64, value: f64) -> Result<()> {
        let mut val = Vec::new();
        len_field(0x0a, tag.as_bytes(), &mut val);
        val.push(0x15);
        val.extend((value as f32).to_le_bytes());
        let mut summary = Vec::new();
        len_field(0x0a, &val, &mut summary);
        let mut ev = Vec::new();
        ev.push(0x09);
        ev.extend(wall_time().to_le_bytes());
        ev.push(0x10);
        varint(step, &mut ev);
        len_field(0x2a, &summary, &mut ev);
        self.record(&ev)
    }

    /// Flushes buffered events to disk.
    pub fn flush(&mut self) -> Result<()> {
        self.w.flush()?;
        Ok(())
    }
}

fn wall_time() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_answer() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn varint_known_answers() {
        let mut v = Vec::new();
        varint(300, &mut v);
        assert_eq!(v, vec![0xAC, 0x02]);
    }

    #[test]
    fn records_are_framed_and_checksummed() {
        let dir = std::env::temp_dir().join(format!("slamdoom-tb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let mut w = EventWriter::create(&dir).expect("create");
        w.scalar("charts/episode_reward", 42, 1.5).expect("scalar");
        w.flush().expect("flush");
        let f = std::fs::read_dir(&dir).expect("ls").next().expect("one file").expect("entry").path();
        let bytes = std::fs::read(&f).expect("read");
        // Walk the records: each length/CRC pair must verify.
        let (mut off, mut n) = (0, 0);
        while off < bytes.len() {
            let len = u64::from_le_bytes(bytes[off..off + 8].try_into().expect("8")) as usize;
            let lcrc = u32::from_le_bytes(bytes[off + 8..off + 12].try_into().expect("4"));
            assert_eq!(lcrc, masked(&bytes[off..off + 8]));
            let data = &bytes[off + 12..off + 12 + len];
            let dcrc = u32::from_le_bytes(bytes[off + 12 + len..off + 16 + len].try_into().expect("4"));
            assert_eq!(dcrc, masked(data));
            off += 16 + len;
            n += 1;
        }
        assert_eq!(n, 2);
        assert!(bytes.windows(21).any(|w| w == b"charts/episode_reward"));
        let _ = std::fs::remove_dir_all(dir);
    }
}
