//! The process's allocator and its settings: mimalloc, freed pages kept, no transparent huge
//! pages (measured reasons at each; the library crates leave allocation to their callers).

/// mimalloc, never purging freed pages: with the system allocator (and with mimalloc's default
/// 10 ms purge) a third of a training step went to the kernel zeroing freshly mapped pages for
/// the large per-step temporaries (measured: 14.1 s → 8.8 s per full 3DMatch step; peak RSS is
/// the step's working set either way).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (v2 and v3 headers; the -sys crate names no
/// constant for it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

pub(crate) fn keep_freed_pages() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: sets a process-wide allocator option; no allocation state is touched.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    }
}

/// No transparent huge pages for this process (Linux), unless `MIMALLOC_ALLOW_THP` says
/// otherwise. mimalloc asks for them on its arenas, and a fresh 2 MiB page is the memory a
/// virtual machine's free-page reporting has handed back to the host: after a few seconds idle,
/// its first touch costs the kernel ~0.5 s per registration (measured on the 3DLoMatch pair: 0.6 s
/// of system time against 0.1 s with 4 KiB pages; warm, in-process runs differ by ~1%).
pub(crate) fn no_huge_pages() {
    #[cfg(target_os = "linux")]
    if std::env::var_os("MIMALLOC_ALLOW_THP").is_none() {
        // SAFETY: PR_SET_THP_DISABLE only sets a flag of this process; no memory is touched.
        unsafe {
            libc::prctl(
                libc::PR_SET_THP_DISABLE,
                1 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            )
        };
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    #[test]
    fn huge_pages_are_turned_off_for_the_process() {
        if std::env::var_os("MIMALLOC_ALLOW_THP").is_some() {
            eprintln!("skipped: MIMALLOC_ALLOW_THP is set, so the process keeps its huge pages");
            return;
        }
        super::no_huge_pages();
        // SAFETY: PR_GET_THP_DISABLE only reads the process's flag.
        let flag = unsafe {
            libc::prctl(
                libc::PR_GET_THP_DISABLE,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            )
        };
        assert_eq!(flag, 1);
    }
}
