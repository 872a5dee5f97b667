//! Progress of long steps, one helper for the pipeline and the command line: an `indicatif` bar on
//! stderr when it is a terminal; otherwise (a log file, CI) a plain line about once a minute with
//! the position, rate and ETA; nothing when `ACTORCAST_NO_PROGRESS` is set.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The environment variable that hides every progress report.
const NO_PROGRESS_VAR: &str = "ACTORCAST_NO_PROGRESS";

/// How often a bar on a stderr that is not a terminal logs a line.
const LOG_EVERY: Duration = Duration::from_secs(60);
/// How often the logging thread looks whether its bar is finished or dropped.
const POLL: Duration = Duration::from_secs(1);

/// A progress bar of `len` steps labelled `what` (e.g. `train`): drawn on stderr when it is a
/// terminal; logged as a line every minute when it is not ([`log_line`]); hidden when
/// [`NO_PROGRESS_VAR`] is set. The logging stops when the bar is finished or dropped.
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    if std::env::var_os(NO_PROGRESS_VAR).is_some() {
        return ProgressBar::hidden();
    }
    if std::io::stderr().is_terminal() {
        let pb = ProgressBar::new(len);
        if let Ok(style) = ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})") {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_prefix(what.to_string());
        return pb;
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
    pb.set_prefix(what.to_string());
    let weak = pb.downgrade();
    // Progress is best effort: without a thread there are no log lines, and the work goes on.
    let _ = std::thread::Builder::new().name(format!("progress-{what}")).spawn(move || {
        let mut waited = Duration::ZERO;
        loop {
            std::thread::sleep(POLL);
            waited += POLL;
            let Some(pb) = weak.upgrade() else { return };
            if pb.is_finished() {
                return;
            }
            if waited >= LOG_EVERY {
                waited = Duration::ZERO;
                eprintln!("{}", log_line(&pb.prefix(), pb.position(), pb.length(), pb.per_sec(), pb.elapsed(), pb.eta(), &pb.message()));
            }
        }
    });
    pb
}

/// One progress line for a log: `[what] pos/len (rate/s, elapsed, eta …) message`.
fn log_line(what: &str, pos: u64, len: Option<u64>, per_sec: f64, elapsed: Duration, eta: Duration, msg: &str) -> String {
    let len = len.map(|l| format!("/{l}")).unwrap_or_default();
    let rate = if per_sec.is_finite() { format!("{per_sec:.1}/s") } else { "-/s".into() };
    let msg = if msg.is_empty() { String::new() } else { format!(" {msg}") };
    format!("[{what}] {pos}{len} ({rate}, {} elapsed, eta {}){msg}", clock(elapsed), clock(eta))
}

/// A duration as `1h 02m`, `3m 07s` or `42s`.
fn clock(d: Duration) -> String {
    let s = d.as_secs();
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, min, sec) => format!("{min}m {sec:02}s"),
        (h, min, _) => format!("{h}h {min:02}m"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_line_holds_position_rate_and_eta() {
        let s = Duration::from_secs;
        assert_eq!(
            log_line("train", 1200, Some(20_000), 20.04, s(60), s(14 * 60 + 7), "loss 0.123"),
            "[train] 1200/20000 (20.0/s, 1m 00s elapsed, eta 14m 07s) loss 0.123"
        );
        assert_eq!(log_line("import", 3, None, f64::NAN, s(42), s(0), ""), "[import] 3 (-/s, 42s elapsed, eta 0s)");
        assert_eq!(clock(s(3 * 3600 + 2 * 60 + 59)), "3h 02m");
    }
}
