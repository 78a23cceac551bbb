//! Subnormal floats treated as zero while a network runs.
//!
//! The weights are flushed when they are trained and loaded, but a subnormal can still arise
//! inside a pass (a tiny weight times a tiny input). On many Intel CPUs each operation on one
//! costs a microcode assist of about a hundred cycles. [`FlushToZero`] sets the CPU's
//! flush-to-zero and denormals-are-zero modes for its lifetime and restores the previous
//! mode when dropped, so the kernels cost the same on every CPU and give the results of the
//! flushed arithmetic. On CPUs without such modes it does nothing.

/// While alive, subnormal inputs and results of floating-point operations on this thread are
/// read and written as zero.
pub struct FlushToZero {
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    saved: u64,
}

#[cfg(target_arch = "x86_64")]
mod mode {
    /// MXCSR flush-to-zero (bit 15) and denormals-are-zero (bit 6).
    const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

    #[inline]
    pub fn enter() -> u64 {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr stores the SSE control register to the given 4-byte location;
        // ldmxcsr loads it with only the two mode bits changed (SSE2 is x86_64's baseline).
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            let set = csr | FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &set, options(nostack, readonly));
        }
        u64::from(csr)
    }

    #[inline]
    pub fn leave(saved: u64) {
        let csr = saved as u32;
        // SAFETY: restores the value stored by `enter`.
        unsafe { std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly)) };
    }
}

#[cfg(target_arch = "aarch64")]
mod mode {
    /// FPCR flush-to-zero (bit 24), which on AArch64 covers inputs and results.
    const FZ: u64 = 1 << 24;

    #[inline]
    pub fn enter() -> u64 {
        let fpcr: u64;
        // SAFETY: reading and writing FPCR only changes this thread's floating-point modes.
        unsafe {
            std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack));
            std::arch::asm!("msr fpcr, {}", in(reg) fpcr | FZ, options(nomem, nostack));
        }
        fpcr
    }

    #[inline]
    pub fn leave(saved: u64) {
        // SAFETY: restores the value read by `enter`.
        unsafe { std::arch::asm!("msr fpcr, {}", in(reg) saved, options(nomem, nostack)) };
    }
}

impl FlushToZero {
    #[inline]
    pub fn new() -> Self {
        Self {
            #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
            saved: mode::enter(),
        }
    }
}

impl Default for FlushToZero {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushToZero {
    #[inline]
    fn drop(&mut self) {
        #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
        mode::leave(self.saved);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[inline(never)]
    fn product(a: f32, b: f32) -> f32 {
        std::hint::black_box(a) * std::hint::black_box(b)
    }

    #[test]
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    fn subnormals_are_zero_inside_and_the_mode_is_restored_outside() {
        let tiny = f32::MIN_POSITIVE / 8.0;
        assert!(tiny.is_subnormal());
        assert!(product(tiny, 1.0) > 0.0);
        {
            let _flush = FlushToZero::new();
            assert_eq!(product(tiny, 1.0), 0.0, "a subnormal input reads as zero");
            assert_eq!(
                product(f32::MIN_POSITIVE, 0.5),
                0.0,
                "a subnormal result is zero"
            );
        }
        assert!(product(tiny, 1.0) > 0.0, "the previous mode is back");
    }
}
