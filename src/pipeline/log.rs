//! The run log of an experiment (`run.log` beside its results): one line per event, stamped
//! with the seconds since the run started, appended and flushed as it happens so a killed run
//! keeps everything up to the kill. A resumed run appends to the same log. Lines can also be
//! echoed to the terminal through [`Progress::message`], which keeps progress bars intact.

use super::progress::Progress;
use crate::io::IoError;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// The log file's name in an experiment's results folder.
pub const LOG_FILE: &str = "run.log";

/// An experiment's run log; shareable between threads.
pub struct RunLog {
    path: PathBuf,
    file: Mutex<File>,
    start: Instant,
}

impl RunLog {
    /// Open (or continue) `dir/run.log`; creates `dir`.
    pub fn open(dir: &Path) -> Result<RunLog, IoError> {
        std::fs::create_dir_all(dir).map_err(|e| IoError::io(dir, e))?;
        let path = dir.join(LOG_FILE);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| IoError::io(&path, e))?;
        Ok(RunLog {
            path,
            file: Mutex::new(file),
            start: Instant::now(),
        })
    }

    /// Append one line (and echo it through `progress` when given).
    pub fn line(&self, message: &str, progress: Option<&Progress>) -> Result<(), IoError> {
        let stamped = format!(
            "[{:>10.3} s] {message}\n",
            self.start.elapsed().as_secs_f64()
        );
        let mut file = self.file.lock().expect("log lock");
        file.write_all(stamped.as_bytes())
            .and_then(|_| file.flush())
            .map_err(|e| IoError::io(&self.path, e))?;
        if let Some(p) = progress {
            p.message(message);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_appended_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("out/sample");
        let log = RunLog::open(&sub).unwrap();
        log.line("detect: 210 grains", None).unwrap();
        drop(log);
        let log = RunLog::open(&sub).unwrap();
        log.line("resumed: 5 states done", None).unwrap();
        let text = std::fs::read_to_string(sub.join(LOG_FILE)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert!(lines[0].starts_with('[') && lines[0].ends_with("s] detect: 210 grains"));
        assert!(lines[1].ends_with("resumed: 5 states done"));
    }
}
