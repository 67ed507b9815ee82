//! Warnings of the library (a stray subfolder skipped, trajectories too short to use, values
//! kept under `outliers = "warn"`, …), each one line, delivered where the caller says: inside
//! [`collect`] they are gathered for the caller (a training run passes them to its
//! [`Progress`](crate::progress::Progress), the Python package to `logging`), elsewhere they go
//! to standard error as `warning: …`.

use std::cell::RefCell;

thread_local! {
    /// The warnings of the innermost [`collect`] on this thread, if one is running.
    static SINK: RefCell<Option<Vec<String>>> = const { RefCell::new(None) };
}

/// Issues the warning `line` (without the `warning: ` prefix).
pub fn warn(line: impl Into<String>) {
    let line = line.into();
    let unclaimed = SINK.with_borrow_mut(|sink| match sink {
        Some(lines) => {
            lines.push(line);
            None
        }
        None => Some(line),
    });
    if let Some(line) = unclaimed {
        eprintln!("warning: {line}");
    }
}

/// Runs `f`, returning its result and the warnings it issued on this thread, in order.
pub fn collect<T>(f: impl FnOnce() -> T) -> (T, Vec<String>) {
    let outer = SINK.with_borrow_mut(|sink| sink.replace(Vec::new()));
    let out = f();
    let lines = SINK.with_borrow_mut(|sink| std::mem::replace(sink, outer));
    (out, lines.unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collected_warnings_are_returned_in_order_and_nested_collects_keep_their_own() {
        let ((inner, inner_lines), lines) = collect(|| {
            warn("first");
            let inner = collect(|| {
                warn("inner");
                7
            });
            warn("second");
            inner
        });
        assert_eq!(inner, 7);
        assert_eq!(inner_lines, ["inner"]);
        assert_eq!(lines, ["first", "second"]);
    }
}
