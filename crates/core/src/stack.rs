//! The layout of a stacked state, shared by the acting frame stack and the
//! replay memory, so that an agent acts on what it learns from.

/// Writes `frames` (oldest first, each `channels` planes of equal size) as
/// one state into `out`: channel-major, and within a channel the frames
/// oldest first (`out[(c * frames.len() + k) * plane ..]` is plane `c` of
/// frame `k`). `out` holds `frames.len()` times a frame's bytes. An
/// iterator, so that callers (the replay, per sampled state) need not
/// collect their frames first.
pub fn write_stack<'a>(frames: impl ExactSizeIterator<Item = &'a [u8]>, channels: usize, out: &mut [u8]) {
    let stack = frames.len();
    for (k, f) in frames.enumerate() {
        let plane = f.len() / channels.max(1);
        for c in 0..channels {
            let dst = (c * stack + k) * plane;
            out[dst..dst + plane].copy_from_slice(&f[c * plane..(c + 1) * plane]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_outside_frames_inside_oldest_first() {
        // Two frames of two 2-byte planes: frame k, channel c holds 10k + c.
        let f0 = [0, 0, 1, 1];
        let f1 = [10, 10, 11, 11];
        let mut out = [0u8; 8];
        write_stack([&f0[..], &f1[..]].into_iter(), 2, &mut out);
        assert_eq!(out, [0, 0, 10, 10, 1, 1, 11, 11]);
    }
}
