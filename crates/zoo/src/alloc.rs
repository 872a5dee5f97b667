//! Allocator settings for training processes.

/// Tunes glibc's `malloc` for training: allocations up to 32 MiB (the most glibc allows) come from the
/// heap instead of fresh `mmap`s, and freed heap memory is kept instead of trimmed back to the OS.
///
/// A training step allocates and frees hundreds of activation and gradient buffers of up to tens of
/// MiB. With glibc's defaults many are returned to the OS when freed and page-faulted in again on
/// the next step: ≈ 12 % of a MobileNet-v2 step at 100 px, batch 64. With this call the process keeps
/// its peak footprint (already needed once per step) and that step trains ≈ 15 % faster on
/// `Device::flex()`. Call it once, early, in a binary that trains (`cargo xtask` does); it affects
/// the whole process. Returns whether the settings were applied: `false` on other C libraries and
/// operating systems, where it does nothing.
pub fn tune_allocator_for_training() -> bool {
    imp::tune()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    #[allow(unsafe_code)]
    pub(super) fn tune() -> bool {
        // SAFETY: `mallopt` takes two integers and only changes allocator parameters; it is safe to
        // call at any time from any thread.
        unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1 }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub(super) fn tune() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn applies_on_glibc() {
        assert!(super::tune_allocator_for_training());
        // Allocation still works afterwards, small and large.
        let v = vec![1.0f32; 10 << 20];
        assert_eq!(v.iter().sum::<f32>(), (10 << 20) as f32);
    }
}
