//! The C allocator's settings for libtorch's pattern of allocation.

/// Environment variables through which glibc's allocator is tuned by hand; when any is set,
/// [`keep_freed_memory`] leaves the allocator as the user set it.
const GLIBC_TUNING: [&str; 4] = [
    "MALLOC_MMAP_THRESHOLD_",
    "MALLOC_TRIM_THRESHOLD_",
    "MALLOC_TOP_PAD_",
    "GLIBC_TUNABLES",
];

/// Lets glibc's allocator keep freed memory for the next allocation instead of handing it
/// back to the kernel at once. A training step allocates and frees the same large tensors
/// (a few MB each) every step; with glibc's defaults the top of the heap above 2× the largest
/// freed block is returned after every step and faulted in again, zeroed, by the next (11 %
/// of CLIP-FT's training time here, `docs/BENCHMARKS.md`). After this, blocks under 32 MiB
/// come from the heap and up to 256 MiB of free heap is kept; peak memory is unchanged.
///
/// Process-wide; call it once at the start (the `vita` command does). Does nothing where
/// the C library is not glibc, or when the environment already tunes it (`MALLOC_*_`,
/// `GLIBC_TUNABLES`). Returns whether it changed the settings.
pub fn keep_freed_memory() -> bool {
    if GLIBC_TUNING.iter().any(|v| std::env::var_os(v).is_some()) {
        return false;
    }
    set()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn set() -> bool {
    // SAFETY: mallopt only changes glibc's tuning parameters; these are valid values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20) == 1
            && libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20) == 1
            && libc::mallopt(libc::M_TOP_PAD, 16 << 20) == 1
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn set() -> bool {
    false
}

#[cfg(test)]
mod tests {
    #[test]
    fn glibc_takes_the_settings_unless_the_environment_tunes_it() {
        let tuned = super::GLIBC_TUNING
            .iter()
            .any(|v| std::env::var_os(v).is_some());
        let glibc = cfg!(all(target_os = "linux", target_env = "gnu"));
        assert_eq!(super::keep_freed_memory(), glibc && !tuned);
    }
}
