//! A campaign run: every experiment in turn, each in its own results folder with its
//! resolved configuration beside the results; a failed experiment (an error or a panic) is
//! recorded and the next one runs. The closing report says which failed and why, and the
//! exit code says whether any did.

use super::log::RunLog;
use crate::config::{Campaign, Experiment};
use crate::io::{IoError, atomic_write};
use crate::report::index::Summary;
use std::fmt::Display;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

/// The resolved configuration's file name in an experiment's results folder.
pub const CONFIG_FILE: &str = "config.toml";

/// Exit code of a campaign in which some experiment failed.
pub const EXIT_FAILED: i32 = 1;

/// What became of one experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub experiment: String,
    pub dir: PathBuf,
    /// The run's summary, or why it failed.
    pub result: Result<Summary, String>,
}

/// Write an experiment's resolved configuration into its results folder.
pub fn write_resolved_config(campaign: &Campaign, e: &Experiment) -> Result<PathBuf, IoError> {
    let path = campaign.experiment_dir(e).join(CONFIG_FILE);
    let text = campaign.resolved_toml(e);
    atomic_write(&path, |w| w.write_all(text.as_bytes()))?;
    Ok(path)
}

/// Run every experiment with `run` (given the experiment and its results folder).
pub fn run_campaign<F, E>(campaign: &Campaign, mut run: F) -> Vec<Outcome>
where
    F: FnMut(&Experiment, &Path) -> Result<Summary, E>,
    E: Display,
{
    campaign
        .experiments
        .iter()
        .map(|e| {
            let dir = campaign.experiment_dir(e);
            let result = match write_resolved_config(campaign, e) {
                Err(err) => Err(err.to_string()),
                Ok(_) => match catch_unwind(AssertUnwindSafe(|| run(e, &dir))) {
                    Ok(r) => r.map_err(|err| format!("{err:#}")),
                    Err(panic) => Err(format!(
                        "internal error (a bug, please report it): {}",
                        panic_message(&*panic)
                    )),
                },
            };
            if let Err(why) = &result {
                // the reason stays beside the results; the closing report prints it anyway
                let _ =
                    RunLog::open(&dir).and_then(|log| log.line(&format!("FAILED: {why}"), None));
            }
            Outcome {
                experiment: e.name.clone(),
                dir,
                result,
            }
        })
        .collect()
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// The closing report (one line per experiment, then a total) and the exit code.
pub fn closing_report(outcomes: &[Outcome]) -> (String, i32) {
    let mut text = String::new();
    let mut failed = Vec::new();
    for o in outcomes {
        match &o.result {
            Ok(s) => text.push_str(&format!(
                "{}\n  results: {}\n",
                s.line(),
                o.dir.join("index.md").display()
            )),
            Err(why) => {
                text.push_str(&format!("{}: FAILED: {why}\n", o.experiment));
                failed.push(o.experiment.as_str());
            }
        }
    }
    let total = format!(
        "{} experiment(s): {} finished, {} failed{}\n",
        outcomes.len(),
        outcomes.len() - failed.len(),
        failed.len(),
        if failed.is_empty() {
            String::new()
        } else {
            format!(" ({})", failed.join(", "))
        }
    );
    text.push_str(&total);
    (text, if failed.is_empty() { 0 } else { EXIT_FAILED })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn campaign(out: &Path) -> Campaign {
        let text = "[defaults]\npixel_size_m = 1e-4\nmethods = [\"cdm\"]\n\
                    [[experiment]]\nname = \"good\"\nfolder = \"g\"\n\
                    [[experiment]]\nname = \"bad\"\nfolder = \"b\"\n\
                    [[experiment]]\nname = \"buggy\"\nfolder = \"c\"\n";
        Campaign::parse(text, Path::new("/c/campaign.toml"))
            .unwrap()
            .with_out(out)
    }

    fn summary(name: &str) -> Summary {
        Summary {
            experiment: name.into(),
            states: 2,
            grains: 10,
            lost_grains: 0,
            placed_rows: 0,
            detections: None,
            walls: None,
            mean_contacts: 20.0,
            kn_n_m: None,
            methods: vec![],
            stage_seconds: vec![("cdm".into(), 0.5)],
            plots: vec![],
        }
    }

    #[test]
    fn a_failed_experiment_does_not_stop_the_others() {
        let dir = tempfile::tempdir().unwrap();
        let c = campaign(dir.path());
        let mut seen = Vec::new();
        let outcomes = run_campaign(&c, |e, d| {
            seen.push(e.name.clone());
            assert_eq!(d, c.experiment_dir(e));
            match e.name.as_str() {
                "good" => Ok(summary("good")),
                "bad" => Err(format!("{}: no pictures", d.display())),
                _ => panic!("index out of range"),
            }
        });
        assert_eq!(seen, ["good", "bad", "buggy"]);
        assert!(outcomes[0].result.is_ok());
        assert!(
            outcomes[1]
                .result
                .as_ref()
                .unwrap_err()
                .contains("no pictures")
        );
        assert!(
            outcomes[2]
                .result
                .as_ref()
                .unwrap_err()
                .contains("index out of range")
        );
        let (text, code) = closing_report(&outcomes);
        assert_eq!(code, EXIT_FAILED);
        assert!(
            text.contains("good: 2 states") && text.contains("good/index.md"),
            "{text}"
        );
        assert!(
            text.contains("bad: FAILED: ")
                && text.ends_with("3 experiment(s): 1 finished, 2 failed (bad, buggy)\n"),
            "{text}"
        );
        // A failure's reason is also in that experiment's run.log.
        let log = std::fs::read_to_string(c.experiment_dir(&c.experiments[1]).join("run.log"));
        assert!(log.unwrap().contains("FAILED: "), "the reason is logged");
        // Each experiment's resolved configuration is beside its results and reads back.
        for e in &c.experiments {
            let written = c.experiment_dir(e).join(CONFIG_FILE);
            let back = Campaign::load(&written).unwrap();
            assert_eq!(back.experiments, vec![e.clone()]);
        }
        let (_, ok) = closing_report(&outcomes[..1]);
        assert_eq!(ok, 0);
    }
}
