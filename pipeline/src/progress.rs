//! Progress bars with ETA for every stage that loops (hidden when stderr is not a terminal or
//! when the run is quiet), so log files stay clean.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Creates the bars of a run.
#[derive(Debug, Clone, Copy, Default)]
pub struct Progress {
    pub hidden: bool,
}

impl Progress {
    pub fn hidden() -> Self {
        Self { hidden: true }
    }

    /// A bar for `len` items of `unit`, labelled with the stage.
    pub fn bar(&self, stage: &str, len: u64, unit: &str) -> ProgressBar {
        let bar = ProgressBar::new(len);
        if self.hidden {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        let template = format!("{stage:<18} {{bar:30}} {{pos}}/{{len}} {unit}, {{elapsed}} (eta {{eta}}) {{msg}}");
        bar.set_style(ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()));
        bar
    }
}
