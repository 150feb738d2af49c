//! Exact checkpoints of the replay memory: every slot, the rings' positions
//! and the prioritised sum tree, so that a resumed run samples from the
//! memory the uninterrupted run would have held.
//!
//! Each stream's ring is saved in chunks of `CHUNK_SLOTS` slots, one
//! zstd-compressed file a chunk (frames, actions, rewards, episode flags),
//! and only the chunks written since the last save are rewritten: a
//! checkpoint every 25k steps rewrites a few of a 500k memory's ~60 chunks.
//! Every file is written to a temporary name and renamed into place, and is
//! named after the checkpoint that wrote it, so a save never overwrites a
//! file an earlier checkpoint still refers to; the [`ReplayIndex`] returned
//! lists the files of this checkpoint, and the caller commits it (with the
//! weights) by writing it atomically. Files no committed index lists can
//! then be deleted ([`ReplayIndex::files`]).

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{EpisodeEnd, PerConfig, Replay};
use crate::sumtree::SumTree;
use crate::{Error, Result};

/// Version of the on-disk layout.
const FORMAT: u32 = 1;

/// zstd level: 1 compresses grey frames ~3x at several hundred MB/s.
const LEVEL: i32 = 1;

/// What a replay checkpoint holds besides its chunk files: the memory's
/// shape, the rings' positions and the file of every chunk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayIndex {
    /// Layout version.
    pub format: u32,
    /// Slots per stream ring.
    pub per_stream: usize,
    /// Bytes per stored frame.
    pub frame_bytes: usize,
    /// Planes per frame.
    pub channels: usize,
    /// Frames per stack.
    pub stack: usize,
    /// n of the n-step returns.
    pub n_step: usize,
    /// Discount of the returns.
    pub gamma: f32,
    /// Slots per chunk file.
    pub chunk_slots: usize,
    /// Per stream: next write position.
    pub head: Vec<usize>,
    /// Per stream: slots filled.
    pub len: Vec<usize>,
    /// Per stream: whether the ring has overwritten a slot.
    pub wrapped: Vec<bool>,
    /// The file of each chunk (stream-major), `None` for chunks never
    /// written.
    pub chunks: Vec<Option<String>>,
    /// The prioritised sum tree's file (prioritised replay only).
    pub tree: Option<String>,
}

impl ReplayIndex {
    /// Every file this checkpoint needs.
    pub fn files(&self) -> impl Iterator<Item = &str> {
        self.chunks.iter().flatten().chain(self.tree.iter()).map(String::as_str)
    }
}

fn io(path: &Path, source: std::io::Error) -> Error {
    Error::Io { path: path.to_path_buf(), source }
}

/// Writes `bytes` compressed to `dir/name` through a temporary file.
fn write_compressed(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let path = dir.join(name);
    let tmp = dir.join(format!("{name}.tmp"));
    let mut enc =
        zstd::Encoder::new(std::fs::File::create(&tmp).map_err(|e| io(&tmp, e))?, LEVEL).map_err(|e| io(&tmp, e))?;
    enc.include_checksum(true).map_err(|e| io(&tmp, e))?;
    std::io::Write::write_all(&mut enc, bytes).map_err(|e| io(&tmp, e))?;
    let f = enc.finish().map_err(|e| io(&tmp, e))?;
    f.sync_all().map_err(|e| io(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| io(&path, e))
}

/// Reads `dir/name` decompressed; it must hold exactly `len` bytes.
fn read_compressed(dir: &Path, name: &str, len: usize) -> Result<Vec<u8>> {
    let path = dir.join(name);
    let f = std::fs::File::open(&path).map_err(|e| io(&path, e))?;
    let mut dec = zstd::Decoder::new(f).map_err(|e| io(&path, e))?;
    let mut out = Vec::with_capacity(len);
    dec.read_to_end(&mut out).map_err(|e| io(&path, e))?;
    if out.len() != len {
        return Err(Error::Replay(format!("{} holds {} bytes, {len} expected", path.display(), out.len())));
    }
    Ok(out)
}

impl Replay {
    /// Slot range `[start, end)` of chunk `c` of a stream (positions).
    fn chunk_range(&self, c: usize) -> (usize, usize) {
        let start = c * self.chunk_slots;
        (start, (start + self.chunk_slots).min(self.per_stream))
    }

    /// Saves the chunks written since the last save, and the sum tree,
    /// into `dir` under names tagged `tag` (e.g. the checkpoint's step; tags
    /// must differ between checkpoints that share `dir`). Returns the index
    /// to commit with the weights.
    pub fn save(&mut self, dir: &Path, tag: u64) -> Result<ReplayIndex> {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let cps = self.chunks_per_stream();
        let fb = self.frame_bytes;
        for stream in 0..self.head.len() {
            for c in 0..cps {
                let k = stream * cps + c;
                if !self.dirty[k] {
                    continue;
                }
                let (a, b) = self.chunk_range(c);
                let (sa, sb) = (self.slot(stream, a), self.slot(stream, b));
                let mut bytes = Vec::with_capacity((sb - sa) * (fb + 7));
                bytes.extend_from_slice(&self.frames[sa * fb..sb * fb]);
                bytes.extend_from_slice(&self.actions[sa..sb]);
                for r in &self.rewards[sa..sb] {
                    bytes.extend_from_slice(&r.to_le_bytes());
                }
                bytes.extend(self.first[sa..sb].iter().map(|&f| u8::from(f)));
                bytes.extend_from_slice(&self.end[sa..sb]);
                let name = format!("replay-s{stream}-c{c}-{tag}.zst");
                write_compressed(dir, &name, &bytes)?;
                self.saved[k] = Some(name);
                self.dirty[k] = false;
            }
        }
        let tree = match &self.tree {
            Some((t, _)) => {
                let (nodes, max) = t.parts();
                let mut bytes = Vec::with_capacity(8 * (nodes.len() + 1));
                bytes.extend_from_slice(&max.to_le_bytes());
                for v in nodes {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
                let name = format!("replay-tree-{tag}.zst");
                write_compressed(dir, &name, &bytes)?;
                Some(name)
            }
            None => None,
        };
        Ok(ReplayIndex {
            format: FORMAT,
            per_stream: self.per_stream,
            frame_bytes: fb,
            channels: self.channels,
            stack: self.stack,
            n_step: self.n_step,
            gamma: self.gamma,
            chunk_slots: self.chunk_slots,
            head: self.head.clone(),
            len: self.len.clone(),
            wrapped: self.wrapped.clone(),
            chunks: self.saved.clone(),
            tree,
        })
    }

    /// Restores into this (empty, freshly built) memory what [`Replay::save`]
    /// wrote to `dir`; the memory must have the index's shape and be
    /// prioritised exactly when the checkpoint was.
    pub fn load(&mut self, dir: &Path, index: &ReplayIndex) -> Result<()> {
        let shape = |what: &str, ours: usize, theirs: usize| {
            if ours == theirs {
                Ok(())
            } else {
                Err(Error::Replay(format!("{what} is {theirs} in the checkpoint but {ours} here")))
            }
        };
        if index.format != FORMAT {
            return Err(Error::Replay(format!("layout version {} (this build reads {FORMAT})", index.format)));
        }
        shape("slots per stream", self.per_stream, index.per_stream)?;
        shape("streams", self.head.len(), index.head.len())?;
        shape("frame bytes", self.frame_bytes, index.frame_bytes)?;
        shape("channels", self.channels, index.channels)?;
        shape("stack", self.stack, index.stack)?;
        shape("n-step", self.n_step, index.n_step)?;
        if self.gamma != index.gamma {
            return Err(Error::Replay(format!("gamma is {} in the checkpoint but {} here", index.gamma, self.gamma)));
        }
        if self.tree.is_some() != index.tree.is_some() {
            return Err(Error::Replay("prioritised in one of the checkpoint and this config only".into()));
        }
        let streams = self.head.len();
        if index.len.len() != streams || index.wrapped.len() != streams {
            return Err(Error::Replay("per-stream positions do not match the streams".into()));
        }
        if index.head.iter().chain(&index.len).any(|&v| v > self.per_stream) {
            return Err(Error::Replay("a ring position lies outside the ring".into()));
        }
        self.chunk_slots = index.chunk_slots.max(1);
        let cps = self.chunks_per_stream();
        shape("chunks", streams * cps, index.chunks.len())?;
        let fb = self.frame_bytes;
        for stream in 0..streams {
            for c in 0..cps {
                let Some(name) = &index.chunks[stream * cps + c] else { continue };
                let (a, b) = self.chunk_range(c);
                let (sa, sb) = (self.slot(stream, a), self.slot(stream, b));
                let n = sb - sa;
                let bytes = read_compressed(dir, name, n * (fb + 7))?;
                let (frames, rest) = bytes.split_at(n * fb);
                let (actions, rest) = rest.split_at(n);
                let (rewards, rest) = rest.split_at(4 * n);
                let (first, end) = rest.split_at(n);
                self.frames[sa * fb..sb * fb].copy_from_slice(frames);
                self.actions[sa..sb].copy_from_slice(actions);
                for (r, b) in self.rewards[sa..sb].iter_mut().zip(rewards.chunks_exact(4)) {
                    *r = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                }
                for (f, &b) in self.first[sa..sb].iter_mut().zip(first) {
                    *f = b != 0;
                }
                if end.iter().any(|&e| e > EpisodeEnd::Truncated.code()) {
                    return Err(Error::Replay(format!("{name}: unknown episode-end code")));
                }
                self.end[sa..sb].copy_from_slice(end);
            }
        }
        if let (Some((tree, _)), Some(name)) = (self.tree.as_mut(), &index.tree) {
            let nodes = 2 * tree.capacity().max(1).next_power_of_two();
            let bytes = read_compressed(dir, name, 8 * (nodes + 1))?;
            let mut vals = bytes.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap_or_default()));
            let max = vals.next().unwrap_or(f64::NAN);
            *tree = SumTree::from_parts(tree.capacity(), vals.collect(), max)
                .ok_or_else(|| Error::Replay(format!("{name}: the sum tree does not fit")))?;
        }
        self.head.clone_from(&index.head);
        self.len.clone_from(&index.len);
        self.wrapped.clone_from(&index.wrapped);
        self.saved.clone_from(&index.chunks);
        self.dirty = vec![false; streams * cps];
        Ok(())
    }

    /// Ends, as truncations, the episodes in progress at the newest slot of
    /// every stream: after a resume the games start afresh, so nothing
    /// follows those slots (their targets bootstrap from the last state
    /// seen, as a time-out's do).
    pub fn cut_episodes(&mut self) {
        for stream in 0..self.head.len() {
            if self.len[stream] == 0 {
                continue;
            }
            let newest = (self.head[stream] + self.per_stream - 1) % self.per_stream;
            let s = self.slot(stream, newest);
            if self.end[s] == EpisodeEnd::Running.code() {
                self.end[s] = EpisodeEnd::Truncated.code();
                let cps = self.chunks_per_stream();
                self.dirty[stream * cps + newest / self.chunk_slots] = true;
            }
        }
    }

    /// The prioritisation settings, if prioritised.
    pub fn per_config(&self) -> Option<&PerConfig> {
        self.tree.as_ref().map(|(_, c)| c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use slamdoom_core::rng::Rng;

    fn filled(per: Option<PerConfig>, steps: u32) -> Replay {
        // Two streams of 25 slots, 4-byte frames in 2 planes, stack 3,
        // 3-step returns, chunks of 7 slots (4 a stream); 60 steps a stream
        // wrap each ring twice. Episodes of 13 steps, alternately terminated
        // and truncated.
        let mut r = Replay::new(50, 2, 4, 2, 3, 3, 0.9, per).with_chunk_slots(7);
        for t in 0..steps {
            for s in 0..2u32 {
                let v = (t * 2 + s) as u8;
                let end = match t % 13 {
                    12 if (t / 13) % 2 == 0 => EpisodeEnd::Terminated,
                    12 => EpisodeEnd::Truncated,
                    _ => EpisodeEnd::Running,
                };
                r.push(
                    s as usize,
                    &[v, v ^ 0x55, v.wrapping_mul(3), 7],
                    (t % 13) as usize,
                    t as f32 * 0.5,
                    end,
                    t % 13 == 0,
                );
            }
        }
        r
    }

    fn same_batches(a: &mut Replay, b: &mut Replay, seed: u64) {
        let (mut ra, mut rb) = (Rng::new(seed), Rng::new(seed));
        for step in [0, 500, 5000] {
            let (x, y) = (a.sample(16, &mut ra, step), b.sample(16, &mut rb, step));
            assert_eq!(x.states, y.states);
            assert_eq!(x.next_states, y.next_states);
            assert_eq!(x.actions, y.actions);
            assert_eq!(x.returns, y.returns);
            assert_eq!(x.discounts, y.discounts);
            assert_eq!(x.weights, y.weights);
            assert_eq!(x.slots, y.slots);
            let td: Vec<f32> = x.returns.iter().map(|r| r.abs() + 0.1).collect();
            a.update_priorities(&x.slots, &td);
            b.update_priorities(&y.slots, &td);
        }
    }

    #[test]
    fn a_restored_replay_holds_the_same_transitions() {
        for per in [None, Some(PerConfig::default())] {
            let dir = std::env::temp_dir().join(format!("slamdoom-replay-{}-{}", std::process::id(), per.is_some()));
            let _ = std::fs::remove_dir_all(&dir);
            let mut a = filled(per.clone(), 60);
            let idx = a.save(&dir, 1).expect("save");
            assert_eq!(idx.chunks.iter().flatten().count(), 8, "every chunk of both rings was written");
            let mut b = filled(per.clone(), 0);
            b.load(&dir, &idx).expect("load");
            // Every slot, flag and position is back.
            assert_eq!((&a.frames, &a.actions, &a.rewards), (&b.frames, &b.actions, &b.rewards));
            assert_eq!(
                (&a.first, &a.end, &a.head, &a.len, &a.wrapped),
                (&b.first, &b.end, &b.head, &b.len, &b.wrapped)
            );
            same_batches(&mut a, &mut b, 9);
            // Go on in both; a second save rewrites only the chunks written
            // since the first (4 steps a stream touch one or two of each
            // ring's 4), and the restored copy samples the same again.
            for m in [&mut a, &mut b] {
                for t in 0..4u8 {
                    m.push(0, &[t, t, t, t], 1, 1.0, EpisodeEnd::Running, false);
                    m.push(1, &[t, 9, t, 9], 2, -1.0, EpisodeEnd::Running, false);
                }
            }
            let idx2 = a.save(&dir, 2).expect("save");
            let rewritten = idx2.chunks.iter().zip(&idx.chunks).filter(|(x, y)| x != y).count();
            assert!((2..=4).contains(&rewritten), "{rewritten} chunks rewritten");
            let mut c = filled(per.clone(), 0);
            c.load(&dir, &idx2).expect("load");
            same_batches(&mut b, &mut c, 10);
            // A memory of another shape, or a damaged file, is refused.
            let mut other = Replay::new(60, 2, 4, 2, 3, 3, 0.9, per.clone()).with_chunk_slots(7);
            assert!(matches!(other.load(&dir, &idx2), Err(Error::Replay(_))));
            let victim = dir.join(idx2.chunks[0].as_ref().expect("chunk 0"));
            std::fs::write(&victim, b"not zstd").expect("damage");
            assert!(filled(per.clone(), 0).load(&dir, &idx2).is_err());
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn cut_episodes_truncate_the_newest_slot_of_each_stream() {
        let mut r = filled(None, 5);
        r.cut_episodes();
        for s in 0..2 {
            let newest = r.slot(s, (r.head[s] + r.per_stream - 1) % r.per_stream);
            assert_eq!(r.end[newest], EpisodeEnd::Truncated.code());
            assert_eq!(r.end[newest - 1], EpisodeEnd::Running.code());
        }
    }
}
