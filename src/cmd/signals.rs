//! SIGINT and SIGTERM for the long-running commands (`track`, `publish`, `poses`,
//! `replay`): the first one asks them to stop ([`houghlo::shutdown`]), they finish the
//! sweep in flight and their outputs, and the process then ends by the same signal (shell
//! status 130 for SIGINT, 143 for SIGTERM; a parent shell or systemd sees a clean stop by
//! that signal). A second one ends the process at once.
//!
//! Both signals are blocked in every thread (the mask is set before any thread starts, and
//! threads inherit it) and taken by one thread in `sigwait`. So no signal handler runs:
//! nothing async-signal-unsafe happens in signal context, a signal cannot land on a thread
//! that ignores it (rayon workers, the main thread waiting for the pool), and the handlers
//! iceoryx2 installs for these signals (which keep only the last signal, and which a
//! following SIGCONT overwrites) never see them.

use std::io::Write;

fn termination_set() -> libc::sigset_t {
    let mut set = std::mem::MaybeUninit::<libc::sigset_t>::uninit();
    // SAFETY: `sigemptyset` initialises the set it is given (it cannot fail for a valid
    // pointer), and `sigaddset` cannot fail for the valid signal numbers given here; the
    // set is read only after `sigemptyset` wrote it.
    unsafe {
        libc::sigemptyset(set.as_mut_ptr());
        libc::sigaddset(set.as_mut_ptr(), libc::SIGINT);
        libc::sigaddset(set.as_mut_ptr(), libc::SIGTERM);
        set.assume_init()
    }
}

/// Blocks SIGINT and SIGTERM and starts the thread that takes them. Call it before any
/// other thread starts (first thing in the command): a thread started earlier keeps the
/// old mask, and a signal landing there would take its default action.
pub fn install() -> anyhow::Result<()> {
    let set = termination_set();
    // SAFETY: `set` is an initialised signal set; a null old-set pointer is allowed.
    let rc = unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
    anyhow::ensure!(rc == 0, "blocking SIGINT/SIGTERM: error {rc}");
    std::thread::Builder::new()
        .name("houghlo-signals".into())
        .spawn(move || {
            loop {
                let mut sig: libc::c_int = 0;
                // SAFETY: `set` is initialised and blocked in this thread (inherited), as
                // `sigwait` requires; `sig` is a valid out pointer.
                if unsafe { libc::sigwait(&set, &mut sig) } != 0 {
                    continue;
                }
                if houghlo::shutdown::requested() {
                    die(sig);
                }
                houghlo::shutdown::request_by_signal(sig);
                eprintln!(
                    "houghlo: {}: finishing the sweep in flight and the outputs (again to \
                     stop at once)",
                    name(sig)
                );
            }
        })?;
    Ok(())
}

fn name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

/// Ends the process by `sig` with its default action (termination), as if it had not been
/// caught: the exit status says which signal ended it.
fn die(sig: i32) -> ! {
    let _ = std::io::stdout().flush();
    let _ = std::io::stderr().flush();
    let mut one = std::mem::MaybeUninit::<libc::sigset_t>::uninit();
    // SAFETY: the default disposition is restored before the signal is unblocked for this
    // thread only and raised at it (`raise` targets the calling thread), so it terminates
    // the process; the set is initialised by `sigemptyset` before use.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
        libc::sigemptyset(one.as_mut_ptr());
        libc::sigaddset(one.as_mut_ptr(), sig);
        libc::pthread_sigmask(libc::SIG_UNBLOCK, one.as_ptr(), std::ptr::null_mut());
        libc::raise(sig);
    }
    // Not reached when the signal terminates the process; the shell's convention otherwise.
    std::process::exit(128 + sig)
}

/// After a command that stopped on a signal finished its outputs: ends the process by that
/// signal. Returns when no signal asked for the stop.
pub fn finish() {
    if let Some(sig) = houghlo::shutdown::signal() {
        die(sig);
    }
}
