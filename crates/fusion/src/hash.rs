//! A small multiplicative hasher for block keys.
//!
//! Written here rather than taken from a crate: the keys are single `u64`s
//! (three packed block coordinates), for which one multiply by an odd
//! constant and a rotate (the Fx scheme of rustc) is all the mixing that a
//! `HashMap` needs, and SipHash's DoS resistance buys nothing. No crate does
//! voxel hashing itself (the block table, allocation near surfaces and the
//! per-block updates are in `voxel.rs`); this is only the hash function.

use std::hash::{BuildHasherDefault, Hasher};

/// Fx-style hasher: `h = (h.rotl(5) ^ word) * K` per 64-bit word.
#[derive(Clone, Copy, Default, Debug)]
pub struct FxHasher(u64);

const K: u64 = 0xf135_7aea_2e62_a9c5;

impl FxHasher {
    #[inline]
    fn add(&mut self, w: u64) {
        self.0 = (self.0.rotate_left(5) ^ w).wrapping_mul(K);
    }
}

impl Hasher for FxHasher {
    #[inline]
    fn finish(&self) -> u64 {
        // Fold the high bits down: hashbrown takes its bucket from the low
        // bits and its tag from the top 7.
        self.0.rotate_left(26)
    }
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for c in bytes.chunks(8) {
            let mut w = [0u8; 8];
            w[..c.len()].copy_from_slice(c);
            self.add(u64::from_le_bytes(w));
        }
    }
    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }
    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.add(i as u64);
    }
    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }
}

/// `BuildHasher` for [`FxHasher`].
pub type FxBuild = BuildHasherDefault<FxHasher>;

/// A `HashMap` with [`FxHasher`].
pub type FxHashMap<K, V> = std::collections::HashMap<K, V, FxBuild>;

/// A `HashSet` with [`FxHasher`].
pub type FxHashSet<K> = std::collections::HashSet<K, FxBuild>;

#[cfg(test)]
mod tests {
    use std::hash::BuildHasher;

    use super::*;

    #[test]
    fn neighbouring_keys_spread_over_buckets() {
        // Packed keys of a 16x16x4 patch of blocks: the low 10 bits of their
        // hashes (what a 1024-bucket table uses) must not collide much.
        let b = FxBuild::default();
        let mut seen = std::collections::HashSet::new();
        for x in 0..16u64 {
            for y in 0..16u64 {
                for z in 0..4u64 {
                    seen.insert(b.hash_one(x | y << 21 | z << 42) & 1023);
                }
            }
        }
        assert!(seen.len() > 550, "only {} of 1024 buckets used by 1024 keys", seen.len());
        assert_ne!(b.hash_one(1u64), b.hash_one(2u64));
    }
}
