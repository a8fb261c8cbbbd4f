//! SIGINT / SIGTERM to the launcher become a graph shutdown.
//!
//! The handler only writes a byte to a pipe (async-signal-safe); a thread reads the pipe and
//! calls [`ShutdownHandle::request`]. Children run in their own process groups, so a terminal's
//! Ctrl-C reaches only the launcher, which then shuts the nodes down in order.

use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::Mutex;

use crate::run::ShutdownHandle;

static PIPE_WRITE: AtomicI32 = AtomicI32::new(-1);
static TARGET: Mutex<Option<ShutdownHandle>> = Mutex::new(None);

extern "C" fn on_signal(_sig: libc::c_int) {
    let fd = PIPE_WRITE.load(Ordering::Relaxed);
    if fd >= 0 {
        // SAFETY: errno access and write(2) are async-signal-safe; the buffer is a live local.
        unsafe {
            let errno = *libc::__errno_location();
            let byte = 1u8;
            libc::write(fd, (&byte as *const u8).cast(), 1);
            *libc::__errno_location() = errno;
        }
    }
}

/// Routes SIGINT and SIGTERM of this process to `handle` (replacing an earlier target).
/// The first call installs the handlers and the reader thread.
pub fn shutdown_on_termination_signals(handle: ShutdownHandle) -> std::io::Result<()> {
    *TARGET.lock().unwrap_or_else(|p| p.into_inner()) = Some(handle);
    if PIPE_WRITE.load(Ordering::Relaxed) >= 0 {
        return Ok(());
    }
    let mut fds = [0 as libc::c_int; 2];
    // SAFETY: `fds` is a valid array of two c_ints for pipe2 to fill.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let [read_fd, write_fd] = fds;
    std::thread::Builder::new()
        .name("launch-signals".into())
        .spawn(move || loop {
            let mut byte = 0u8;
            // SAFETY: reading one byte into a live local from a pipe fd this thread owns.
            let n = unsafe { libc::read(read_fd, (&mut byte as *mut u8).cast(), 1) };
            if n == 1 {
                if let Some(h) = TARGET.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
                    h.request();
                }
            } else if n < 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) {
                continue;
            } else {
                break;
            }
        })?;
    PIPE_WRITE.store(write_fd, Ordering::Relaxed);
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is valid; we set a plain handler with an empty mask and
        // SA_RESTART so interrupted syscalls elsewhere resume.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            if libc::sigaction(sig, &action, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
    }
    Ok(())
}
