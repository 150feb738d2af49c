//! A sum tree for proportional prioritised replay (Schaul et al. 2016).
//!
//! Leaves hold priorities; every inner node holds the sum of its children,
//! so sampling a leaf with probability p_i / sum p is one descent, and an
//! update is one ascent: O(log n) each.

/// Binary sum tree over `capacity` leaves.
#[derive(Clone, Debug)]
pub struct SumTree {
    cap: usize,
    /// Size of the leaf level (capacity rounded up to a power of two).
    leaves: usize,
    nodes: Vec<f64>,
    max_priority: f64,
}

impl SumTree {
    /// A tree of `capacity` leaves, all zero.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        Self { cap: capacity, leaves, nodes: vec![0.0; 2 * leaves], max_priority: 1.0 }
    }

    /// Number of leaves.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Sum of all priorities.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Largest priority ever set (new items get it, so each is seen once).
    pub fn max_priority(&self) -> f64 {
        self.max_priority
    }

    /// The priority of leaf `i`.
    pub fn get(&self, i: usize) -> f64 {
        self.nodes[self.leaves + i]
    }

    /// Sets leaf `i` to `p` (>= 0, finite) and updates the sums above it.
    pub fn set(&mut self, i: usize, p: f64) {
        assert!(i < self.cap, "leaf {i} out of range {}", self.cap);
        assert!(p.is_finite() && p >= 0.0, "priority must be finite and >= 0, got {p}");
        self.max_priority = self.max_priority.max(p);
        let mut n = self.leaves + i;
        self.nodes[n] = p;
        while n > 1 {
            n /= 2;
            self.nodes[n] = self.nodes[2 * n] + self.nodes[2 * n + 1];
        }
    }

    /// The whole tree (every node's sum, leaves last) and its max priority,
    /// for an exact checkpoint.
    pub fn parts(&self) -> (&[f64], f64) {
        (&self.nodes, self.max_priority)
    }

    /// A tree of `capacity` leaves restored from [`SumTree::parts`]; `None`
    /// when the node count does not fit the capacity.
    pub fn from_parts(capacity: usize, nodes: Vec<f64>, max_priority: f64) -> Option<Self> {
        let leaves = capacity.max(1).next_power_of_two();
        (nodes.len() == 2 * leaves && max_priority.is_finite()).then_some(Self {
            cap: capacity,
            leaves,
            nodes,
            max_priority,
        })
    }

    /// The leaf where the running sum first exceeds `mass`, for `mass` in
    /// `[0, total)`. Leaves of priority zero are never returned.
    pub fn find(&self, mass: f64) -> usize {
        let mut m = mass.clamp(0.0, self.total());
        let mut n = 1;
        while n < self.leaves {
            let left = self.nodes[2 * n];
            if m < left || self.nodes[2 * n + 1] <= 0.0 {
                n *= 2;
            } else {
                m -= left;
                n = 2 * n + 1;
            }
        }
        let mut i = n - self.leaves;
        // Rounding can land on an empty leaf at the right edge: step back.
        while self.get(i) <= 0.0 && i > 0 {
            i -= 1;
        }
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_finds_known_answers() {
        let mut t = SumTree::new(5);
        for (i, p) in [1.0, 2.0, 3.0, 4.0, 0.0].into_iter().enumerate() {
            t.set(i, p);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.find(0.0), 0);
        assert_eq!(t.find(0.99), 0);
        assert_eq!(t.find(1.0), 1);
        assert_eq!(t.find(2.99), 1);
        assert_eq!(t.find(3.0), 2);
        assert_eq!(t.find(6.0), 3);
        assert_eq!(t.find(9.999), 3);
        assert_eq!(t.find(10.0), 3, "the top end never lands on the empty leaf");
        t.set(2, 0.5);
        assert_eq!(t.total(), 7.5);
        assert_eq!(t.max_priority(), 4.0);
    }

    #[test]
    fn sampling_frequencies_follow_priorities() {
        let mut t = SumTree::new(4);
        for (i, p) in [1.0, 0.0, 3.0, 6.0].into_iter().enumerate() {
            t.set(i, p);
        }
        let mut counts = [0usize; 4];
        let n = 100_000;
        for k in 0..n {
            // Stratified, deterministic masses.
            counts[t.find((k as f64 + 0.5) / n as f64 * t.total())] += 1;
        }
        assert_eq!(counts[1], 0);
        for (i, p) in [(0, 0.1), (2, 0.3), (3, 0.6)] {
            assert!((counts[i] as f64 / n as f64 - p).abs() < 1e-3, "{counts:?}");
        }
    }
}
