//! Standard output for a person or a pipe: a line written, or, once the reader has gone
//! (`tenon … | head`), nothing more and no error. `println!` panics on a closed pipe; these
//! never do, and [`closed`] tells a command whose only work is printing that it can stop.

use std::fmt::Arguments;
use std::io::{ErrorKind, Write};
use std::sync::atomic::{AtomicBool, Ordering};

static CLOSED: AtomicBool = AtomicBool::new(false);

/// Writes `args` and a newline to standard output, unless the reader has gone.
pub fn line(args: Arguments<'_>) {
    write(&format!("{args}\n"));
}

/// Writes `text` as it is to standard output, unless the reader has gone.
pub fn write(text: &str) {
    if CLOSED.load(Ordering::Relaxed) {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // A closed pipe ends the output; any other failure of standard output (a full
        // disk behind a redirect) does too, as there is nowhere left to say it but stderr.
        if e.kind() != ErrorKind::BrokenPipe {
            eprintln!("standard output failed: {e}; nothing more is printed there");
        }
        CLOSED.store(true, Ordering::Relaxed);
    }
}

/// Whether standard output has been closed by its reader (or failed).
pub fn closed() -> bool {
    CLOSED.load(Ordering::Relaxed)
}

/// `println!` that ends quietly on a closed pipe ([`line`]).
#[macro_export]
macro_rules! outln {
    () => { $crate::out::write("\n") };
    ($($arg:tt)*) => { $crate::out::line(format_args!($($arg)*)) };
}
