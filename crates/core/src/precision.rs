//! Which arithmetic the networks compute in: f32, or bfloat16 mixed
//! precision where the CPU has native bf16 instructions (oneDNN then runs
//! convolutions and matrix products 1.5-3x faster than in f32 on this
//! project's networks; emulated bf16 elsewhere would be slower).

use serde::{Deserialize, Serialize};

/// Arithmetic of a network's hidden layers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Everything in f32.
    F32,
    /// Mixed precision: hidden layers in bfloat16; weights, optimiser
    /// state, output layers and losses in f32.
    Bf16,
    /// `bf16` on a CPU that computes it natively, `f32` elsewhere (CUDA
    /// included, where bf16 is untested here).
    #[default]
    Auto,
}

impl Precision {
    /// Whether to compute in bf16, on a CPU (`on_cpu`) or another device.
    pub fn uses_bf16(self, on_cpu: bool) -> bool {
        match self {
            Precision::F32 => false,
            Precision::Bf16 => true,
            Precision::Auto => on_cpu && cpu_has_native_bf16(),
        }
    }
}

/// Whether the CPU has AVX512-BF16 (and so oneDNN's native bf16 kernels;
/// AMX detection is not stable in std yet, and AMX-BF16 CPUs have
/// AVX512-BF16 too).
pub fn cpu_has_native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolves_as_documented() {
        assert!(!Precision::F32.uses_bf16(true));
        assert!(Precision::Bf16.uses_bf16(false));
        assert!(!Precision::Auto.uses_bf16(false));
        assert_eq!(Precision::Auto.uses_bf16(true), cpu_has_native_bf16());
        let p: Precision = serde_json::from_str("\"bf16\"").expect("parses");
        assert_eq!(p, Precision::Bf16);
    }
}
