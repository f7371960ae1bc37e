//! What a command prints on stdout, without panicking when the reader
//! goes away: `laser schema | head -1` closes the pipe after one line,
//! and `println!` would panic on the next. [`outln!`](crate::outln) and
//! [`out!`](crate::out) return the `io::Error` instead, `?` carries it up
//! with its context, and [`is_closed_pipe`] lets `main` end quietly.

use std::io;

/// `println!` that returns the write's `io::Result` instead of panicking.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        ::std::writeln!(::std::io::stdout().lock(), $($arg)*)
    }};
}

/// `print!` that returns the write's `io::Result` instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        ::std::write!(::std::io::stdout().lock(), $($arg)*)
    }};
}

/// Whether an error is, at its root or anywhere in its chain, a write to
/// a reader that went away (`EPIPE`): the output was cut short on
/// purpose, and there is nothing to report.
#[must_use]
pub fn is_closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|cause| {
        cause
            .downcast_ref::<io::Error>()
            .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
    })
}

#[cfg(test)]
mod tests {
    use anyhow::Context as _;

    use super::*;

    #[test]
    fn a_closed_pipe_is_found_under_any_context_and_nothing_else_is() {
        let closed: anyhow::Result<()> =
            Err(io::Error::from(io::ErrorKind::BrokenPipe)).context("cannot print the schemas");
        let e = closed.context("laser schema").expect_err("an error");
        assert!(is_closed_pipe(&e), "{e:#}");
        let full: anyhow::Result<()> =
            Err(io::Error::from(io::ErrorKind::StorageFull)).context("cannot print");
        assert!(!is_closed_pipe(&full.expect_err("an error")));
        assert!(!is_closed_pipe(&anyhow::anyhow!("broken pipe")));
    }
}
