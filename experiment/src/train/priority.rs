//! Scheduling priorities: the threads that are not the learner's yield the cores to it.

/// Lowers the calling thread's scheduling priority (its nice value + 10, this thread only).
///
/// In one process the learner is the critical path: every stage needs its planned updates,
/// and several actors wait for them anyway (the samples-per-insert limit). The evaluations,
/// and the actors when there are several, run at a lower priority so that they fill the cores
/// the learner leaves idle instead of taking them from it: with 4 actors on 2 cores they
/// slowed its updates (insertion 13.6 updates/s against 18.4 with 1 actor).
pub fn yield_to_learner() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: nice(2) only changes a scheduling attribute; on Linux the nice value is
        // per thread, so it applies to the calling thread alone, and raising one's own nice
        // (capped at 19) needs no privilege. It returns the new value, or −1 with errno set.
        let r = unsafe {
            *libc::__errno_location() = 0;
            libc::nice(10)
        };
        if r == -1 && std::io::Error::last_os_error().raw_os_error() != Some(0) {
            tracing::debug!(
                "could not lower a worker thread's priority: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    fn own_nice() -> i32 {
        // SAFETY: getpriority reads the calling thread's nice value (PRIO_PROCESS, who = 0).
        unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
    }

    #[test]
    fn a_worker_lowers_its_own_priority_and_no_other_threads() {
        let before = own_nice();
        let (worker_before, worker_after) = std::thread::spawn(|| {
            let b = own_nice();
            super::yield_to_learner();
            (b, own_nice())
        })
        .join()
        .expect("worker");
        assert_eq!(worker_before, before);
        assert_eq!(worker_after, (before + 10).min(19));
        assert_eq!(own_nice(), before, "the calling thread keeps its priority");
    }
}
