//! Progress on stderr for the long commands, only when a person is watching.

use std::io::IsTerminal;
use std::path::Path;

/// Progress on stderr (indicatif), only when a person is watching: nothing at all when
/// stderr is a file or a pipe.
pub(super) struct Progress {
    bar: indicatif::ProgressBar,
}

/// A spinner with the elapsed time and what is being done.
fn spinner_style() -> indicatif::ProgressStyle {
    indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner())
}

impl Progress {
    pub(super) fn new() -> Progress {
        let bar = if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new_spinner();
            bar.set_style(spinner_style());
            bar.enable_steady_tick(std::time::Duration::from_millis(120));
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        Progress { bar }
    }

    pub(super) fn say(&self, what: &str) {
        self.bar.set_message(what.to_string());
    }

    /// Reading a file: a bar over its bytes, for the time it is read.
    pub(super) fn reading(
        &self,
        path: &Path,
    ) -> impl FnOnce(std::fs::File) -> Box<dyn std::io::Read> {
        let bar = self.bar.clone();
        let name = path.display().to_string();
        move |file| {
            if bar.is_hidden() {
                return Box::new(file);
            }
            let size = file.metadata().map_or(0, |m| m.len());
            bar.set_length(size);
            bar.set_position(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] reading {msg} {bytes}/{total_bytes} ({bytes_per_sec}, {eta} left)",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_message(name);
            Box::new(bar.wrap_read(file))
        }
    }

    /// Back to a message after a file.
    pub(super) fn spin(&self, what: &str) {
        if !self.bar.is_hidden() {
            self.bar.set_style(spinner_style());
        }
        self.say(what);
    }

    pub(super) fn done(&self) {
        self.bar.finish_and_clear();
    }
}
