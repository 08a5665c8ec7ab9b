//! Denormal floats flushed to zero on the training thread, as PyTorch's
//! `torch.set_flush_denormal(True)` does.
//!
//! Adam's second moments decay by 0.999 a step, and the moments of units
//! that stop receiving gradient drift through the denormal range, where
//! every multiply, square root and division takes a slow microcoded path.
//! Measured on the 256-256 network's update (`cargo bench --bench
//! hot_path`), that path was most of the optimiser's time. Flushing changes
//! values below 1.2e-38 (f32) and 2.2e-308 (f64) to zero and nothing else;
//! the environments' f64 dynamics never come near that range.
//!
//! The mode is per thread: call [`flush_denormals`] on the thread that runs
//! libtorch before it starts its own threads (they inherit the mode).

/// Sets flush-to-zero and denormals-are-zero for the calling thread.
#[cfg(target_arch = "x86_64")]
pub fn flush_denormals() {
    // MXCSR bit 15: flush results to zero; bit 6: treat denormal inputs as zero.
    const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);
    let mut csr: u32 = 0;
    // SAFETY: stmxcsr and ldmxcsr read and write this thread's SSE control
    // and status register through a valid pointer to a local u32; setting
    // these two bits changes only how denormal numbers are treated.
    unsafe {
        std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
        csr |= FTZ_DAZ;
        std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack));
    }
}

/// Sets flush-to-zero for the calling thread (FPCR.FZ).
#[cfg(target_arch = "aarch64")]
pub fn flush_denormals() {
    const FZ: u64 = 1 << 24;
    let mut fpcr: u64;
    // SAFETY: reads and writes this thread's floating-point control
    // register; the FZ bit changes only how denormal numbers are treated.
    unsafe {
        std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack));
        std::arch::asm!("msr fpcr, {}", in(reg) fpcr | FZ, options(nomem, nostack));
    }
}

/// Elsewhere denormals keep IEEE semantics.
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
pub fn flush_denormals() {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn denormal_results_become_zero_on_this_thread_only() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let before = std::thread::spawn(move || tiny / std::hint::black_box(2.0f32))
            .join()
            .expect("thread");
        assert!(before > 0.0, "IEEE default keeps the denormal");
        let after = std::thread::spawn(move || {
            flush_denormals();
            tiny / std::hint::black_box(2.0f32)
        })
        .join()
        .expect("thread");
        if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
            assert_eq!(after, 0.0);
        }
    }
}
