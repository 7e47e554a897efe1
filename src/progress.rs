//! Progress of a posterior run on standard error, as `beadfit sample` shows it: a bar
//! when standard error is a terminal, else a line every tenth of the run (logs), and a
//! note when the sampler starts again for an exact leave-one-recording-out refit. (The
//! Python bindings report through the interpreter instead, so notebooks show it.)

use std::io::IsTerminal;
use std::time::Instant;

use beadfit_infer::sample::Progress;

/// Reports a sampler's [`Progress`] on standard error (see the module docs).
#[derive(Debug)]
pub struct SampleProgress {
    bar: Option<indicatif::ProgressBar>,
    last_logged: u64,
    last_seen: u64,
    start: Instant,
}

impl Default for SampleProgress {
    fn default() -> Self {
        Self::new()
    }
}

impl SampleProgress {
    /// A reporter; the bar only if standard error is a terminal.
    pub fn new() -> SampleProgress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} iterations  {per_sec}  ETA {eta}  {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        SampleProgress {
            bar,
            last_logged: 0,
            last_seen: 0,
            start: Instant::now(),
        }
    }

    /// Shows one iteration's progress.
    pub fn update(&mut self, p: &Progress) {
        if p.iteration < self.last_seen {
            // The sampler started again: an exact leave-one-recording-out refit.
            let say = "sample: another run, refitting without one recording (its PSIS-LOO \
                       Pareto k is too high; [sample] loo_refit)";
            match &self.bar {
                Some(b) => b.println(say),
                None => eprintln!("{say}"),
            }
            self.last_logged = 0;
        }
        self.last_seen = p.iteration;
        let total = p.total_iterations.max(1);
        match &self.bar {
            Some(b) => {
                b.set_length(p.total_iterations);
                b.set_position(p.iteration);
                b.set_message(format!(
                    "acceptance {:.2}, failures {}",
                    p.acceptance, p.failures
                ));
            }
            None => {
                if p.iteration * 10 / total > self.last_logged * 10 / total
                    || p.iteration == p.total_iterations
                {
                    eprintln!(
                        "sample: iteration {}/{} ({:.0} s), acceptance {:.2}, failures {}",
                        p.iteration,
                        p.total_iterations,
                        self.start.elapsed().as_secs_f64(),
                        p.acceptance,
                        p.failures
                    );
                    self.last_logged = p.iteration;
                }
            }
        }
    }

    /// Clears the bar.
    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}
