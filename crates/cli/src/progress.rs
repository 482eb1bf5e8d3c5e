//! Progress bars on stderr: the library's [`Progress`] reports (evaluation, reconstruction,
//! training) drawn with indicatif.

use sgnet::evaluate::Progress;

/// A progress bar on stderr (hidden when stderr is not a terminal, e.g. under CI or --json pipes).
pub fn progress(len: usize, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    let style =
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(what.to_string());
    bar
}

/// The library's progress reports drawn as a bar.
pub struct Bar(pub indicatif::ProgressBar);

impl Bar {
    pub fn new() -> Self {
        Bar(progress(0, ""))
    }
}

impl Progress for Bar {
    fn start(&mut self, len: usize, what: &str) {
        self.0.reset();
        self.0.set_length(len as u64);
        self.0.set_prefix(what.to_string());
    }
    fn advance(&mut self, done: usize, msg: &str) {
        self.0.set_position(done as u64);
        self.0.set_message(msg.to_string());
    }
    fn finish(&mut self) {
        self.0.finish_and_clear();
    }
}
