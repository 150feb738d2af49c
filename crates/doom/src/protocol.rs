//! The binary pipe protocol between Rust and `worker/worker.py`.
//!
//! Every message, both ways, is a little-endian `u32` length followed by that
//! many bytes. Requests: `u8 opcode` then a payload (INIT: JSON config;
//! RESET: `u64` seed; STEP: `u32` action index; CLOSE: nothing). Replies start
//! with `u8 status` (0 ok, 1 error followed by a UTF-8 message).
//!
//! An observation reply (RESET, STEP) is, after the status byte:
//!
//! | field | layout |
//! |---|---|
//! | flags | u8: 1 done, 2 dead, 4 has state, 8 has sectors |
//! | reserved | u16 |
//! | tic | u32 episode time |
//! | reward, total | f64 engine reward of this step, of the episode |
//! | vars | u16 n, then n f64 (`FIXED_VARS` of the worker, then the scenario's) |
//! | screen | h*w*3 RGB24 bytes (has state) |
//! | depth | h*w bytes (has state, depth enabled) |
//! | labels | h*w bytes, u16 n, n x (u8 value, u32 id, u16 name, 4 x u16 box, 3 x f32 pos) |
//! | objects | u16 n, n x (u32 id, u16 name, 4 x f32: x, y, z, angle) |
//! | sectors | u16 n, n x (f32 floor, f32 ceiling, u16 m, m x (4 x f32, u8 blocking)) |
//! | new names | u16 n, n x (u8 len, bytes): appended to the name table |
//!
//! Names are sent once and then referred to by index, which keeps a step's
//! ground truth to a few kilobytes.

use std::sync::Arc;

use slamdoom_core::{Label, Line, ObjectClass, Sector, WorldObject};

use crate::{Error, Result};

/// Request opcodes.
pub mod op {
    pub const INIT: u8 = 1;
    pub const RESET: u8 = 2;
    pub const STEP: u8 = 3;
    pub const CLOSE: u8 = 4;
}

const FLAG_DONE: u8 = 1;
const FLAG_DEAD: u8 = 2;
const FLAG_STATE: u8 = 4;
const FLAG_SECTORS: u8 = 8;

/// Number of game variables the worker always sends first.
pub const FIXED_VARS: usize = 10;

/// Which optional parts the worker was asked to send.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub width: usize,
    pub height: usize,
    pub depth: bool,
    pub labels: bool,
    pub objects: bool,
}

/// A decoded observation reply, borrowing nothing.
#[derive(Debug, Default)]
pub struct Reply {
    pub done: bool,
    pub dead: bool,
    pub tic: u32,
    pub reward: f64,
    pub total_reward: f64,
    pub vars: Vec<f64>,
    /// Present when the engine had a state (not at episode end).
    pub frame: Option<Frame>,
    pub sectors: Option<Vec<Sector>>,
}

/// The per-step buffers and lists.
#[derive(Debug, Default)]
pub struct Frame {
    pub rgb: Vec<u8>,
    pub depth: Option<Vec<u8>>,
    pub labels_buffer: Option<Vec<u8>>,
    pub labels: Vec<Label>,
    pub objects: Vec<WorldObject>,
}

/// A bounds-checked little-endian reader.
pub struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| {
            Error::Protocol(format!("reply truncated: wanted {n} bytes at {} of {}", self.pos, self.buf.len()))
        })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn arr<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    pub fn u16(&mut self) -> Result<u16> {
        Ok(u16::from_le_bytes(self.arr()?))
    }
    pub fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.arr()?))
    }
    pub fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.arr()?))
    }
    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.arr()?))
    }
    pub fn rest(&self) -> usize {
        self.buf.len() - self.pos
    }
}

/// Splits a reply into ok payload or the worker's error message.
pub fn check_status(msg: &[u8]) -> Result<&[u8]> {
    match msg.first() {
        Some(0) => Ok(&msg[1..]),
        Some(1) => Err(Error::Rejected(String::from_utf8_lossy(&msg[1..]).into_owned())),
        Some(s) => Err(Error::Protocol(format!("unknown status byte {s}"))),
        None => Err(Error::Protocol("empty reply".into())),
    }
}

/// The worker's name table, with each name's class looked up once.
#[derive(Debug, Default)]
pub struct Names {
    names: Vec<(Arc<str>, Option<ObjectClass>)>,
}

impl Names {
    fn push(&mut self, s: &str) {
        self.names.push((Arc::from(s), ObjectClass::classify(s)));
    }

    fn get(&self, i: u16) -> Result<(Arc<str>, Option<ObjectClass>)> {
        self.names.get(i as usize).cloned().ok_or_else(|| Error::Protocol(format!("name index {i} not in table")))
    }
}

/// Decodes an observation reply (status byte already stripped). New names
/// are appended to `names` first: they come last in the message, so the
/// lists are decoded after them.
pub fn decode_observation(body: &[u8], layout: &Layout, names: &mut Names) -> Result<Reply> {
    let mut c = Cursor::new(body);
    let flags = c.u8()?;
    let _reserved = c.u16()?;
    let tic = c.u32()?;
    let reward = c.f64()?;
    let total_reward = c.f64()?;
    let nvars = c.u16()? as usize;
    let vars = (0..nvars).map(|_| c.f64()).collect::<Result<Vec<_>>>()?;
    let mut reply = Reply {
        done: flags & FLAG_DONE != 0,
        dead: flags & FLAG_DEAD != 0,
        tic,
        reward,
        total_reward,
        vars,
        frame: None,
        sectors: None,
    };
    let (w, h) = (layout.width, layout.height);
    // Raw sections are sliced first; lists that refer to names are decoded
    // once the names at the end of the message are known.
    let mut label_recs: &[u8] = &[];
    let mut object_recs: &[u8] = &[];
    if flags & FLAG_STATE != 0 {
        let mut f = Frame { rgb: c.take(w * h * 3)?.to_vec(), ..Frame::default() };
        if layout.depth {
            f.depth = Some(c.take(w * h)?.to_vec());
        }
        if layout.labels {
            f.labels_buffer = Some(c.take(w * h)?.to_vec());
            let n = c.u16()? as usize;
            label_recs = c.take(n * 27)?;
        }
        if layout.objects {
            let n = c.u16()? as usize;
            object_recs = c.take(n * 22)?;
        }
        reply.frame = Some(f);
    }
    if flags & FLAG_SECTORS != 0 {
        let n = c.u16()? as usize;
        let mut secs = Vec::with_capacity(n);
        for _ in 0..n {
            let floor = c.f32()?;
            let ceiling = c.f32()?;
            let m = c.u16()? as usize;
            let mut lines = Vec::with_capacity(m);
            for _ in 0..m {
                lines.push(Line { x1: c.f32()?, y1: c.f32()?, x2: c.f32()?, y2: c.f32()?, blocking: c.u8()? != 0 });
            }
            secs.push(Sector { floor, ceiling, lines });
        }
        reply.sectors = Some(secs);
    }
    let nnames = c.u16()?;
    for _ in 0..nnames {
        let len = c.u8()? as usize;
        let s = std::str::from_utf8(c.take(len)?).map_err(|e| Error::Protocol(format!("bad name: {e}")))?;
        names.push(s);
    }
    if c.rest() != 0 {
        return Err(Error::Protocol(format!("{} unexpected trailing bytes", c.rest())));
    }
    if let Some(f) = reply.frame.as_mut() {
        let mut lc = Cursor::new(label_recs);
        while lc.rest() > 0 {
            let value = lc.u8()?;
            let object_id = lc.u32()?;
            let (name, class) = names.get(lc.u16()?)?;
            let bbox = [lc.u16()?, lc.u16()?, lc.u16()?, lc.u16()?];
            let position = [lc.f32()?, lc.f32()?, lc.f32()?];
            f.labels.push(Label { value, object_id, name, class, bbox, position });
        }
        let mut oc = Cursor::new(object_recs);
        while oc.rest() > 0 {
            let id = oc.u32()?;
            let (name, class) = names.get(oc.u16()?)?;
            let position = [oc.f32()?, oc.f32()?, oc.f32()?];
            let angle = oc.f32()?;
            f.objects.push(WorldObject { id, name, class, position, angle });
        }
    }
    Ok(reply)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn head(flags: u8, vars: &[f64]) -> Vec<u8> {
        let mut b = vec![flags, 0, 0];
        b.extend(7u32.to_le_bytes());
        b.extend(0.5f64.to_le_bytes());
        b.extend(1.5f64.to_le_bytes());
        b.extend((vars.len() as u16).to_le_bytes());
        for v in vars {
            b.extend(v.to_le_bytes());
        }
        b
    }

    #[test]
    fn decodes_a_hand_made_reply_with_labels_and_a_new_name() {
        let layout = Layout { width: 2, height: 1, depth: true, labels: true, objects: false };
        let mut b = head(FLAG_STATE, &[3.0, 100.0]);
        b.extend([1, 2, 3, 4, 5, 6]); // rgb
        b.extend([9, 8]); // depth
        b.extend([0, 17]); // labels buffer
        b.extend(1u16.to_le_bytes());
        b.push(17);
        b.extend(42u32.to_le_bytes());
        b.extend(0u16.to_le_bytes());
        for v in [1u16, 0, 1, 1] {
            b.extend(v.to_le_bytes());
        }
        for v in [10f32, 20.0, 0.0] {
            b.extend(v.to_le_bytes());
        }
        b.extend(1u16.to_le_bytes());
        b.push(7);
        b.extend(b"Medikit");
        let mut names = Names::default();
        let r = decode_observation(&b, &layout, &mut names).expect("decodes");
        assert_eq!((r.tic, r.reward, r.total_reward), (7, 0.5, 1.5));
        assert_eq!(r.vars, vec![3.0, 100.0]);
        let f = r.frame.expect("has a frame");
        assert_eq!(f.rgb, vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(f.depth, Some(vec![9, 8]));
        assert_eq!(f.labels.len(), 1);
        assert_eq!(&*f.labels[0].name, "Medikit");
        assert_eq!(f.labels[0].class, Some(ObjectClass::HealthPack));
        assert_eq!(f.labels[0].bbox, [1, 0, 1, 1]);
        assert_eq!(names.get(0).expect("one name").1, Some(ObjectClass::HealthPack));
    }

    #[test]
    fn truncated_and_trailing_bytes_are_errors() {
        let layout = Layout { width: 2, height: 1, depth: false, labels: false, objects: false };
        let mut b = head(FLAG_STATE | FLAG_DONE, &[]);
        b.extend([1, 2, 3]);
        assert!(matches!(decode_observation(&b, &layout, &mut Names::default()), Err(Error::Protocol(_))));
        let mut b = head(FLAG_DONE, &[]);
        b.extend(0u16.to_le_bytes());
        b.push(99);
        assert!(matches!(decode_observation(&b, &layout, &mut Names::default()), Err(Error::Protocol(_))));
        let mut b = head(FLAG_DONE | FLAG_DEAD, &[]);
        b.extend(0u16.to_le_bytes());
        let r = decode_observation(&b, &layout, &mut Names::default()).expect("decodes");
        assert!(r.done && r.dead && r.frame.is_none());
    }
}
