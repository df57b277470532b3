//! Progress bars on stderr (hidden when stderr is not a terminal, as in CI logs).

use std::sync::Mutex;

use indicatif::{ProgressBar, ProgressStyle};
use visor_core::study::Progress;

/// A bar over `len` units with a message prefix.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// One bar per stage of a library study (reproduce, sweep, bias).
#[derive(Default)]
pub struct StageBars(Mutex<Option<ProgressBar>>);

impl StageBars {
    /// Clears the last stage's bar.
    pub fn finish(&self) {
        if let Some(b) = self.0.lock().expect("bar").take() {
            b.finish_and_clear();
        }
    }
}

impl Progress for StageBars {
    fn stage(&self, name: &str, total: u64) {
        self.finish();
        *self.0.lock().expect("bar") = Some(bar(total, name));
    }
    fn advance(&self, units: u64) {
        if let Some(b) = self.0.lock().expect("bar").as_ref() {
            b.inc(units);
        }
    }
    fn note(&self, line: &str) {
        match self.0.lock().expect("bar").as_ref() {
            Some(b) => b.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
}
