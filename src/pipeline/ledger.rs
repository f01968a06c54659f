//! Resume: a per-experiment ledger of the states each stage has finished, and the per-state
//! parts those stages wrote, so a killed run starts again where it stopped and ends with the
//! same files as an uninterrupted run.
//!
//! A stage finishes a state by writing its rows as a part file (`resume/<stage>/<state>.csv`,
//! atomically) and then recording the state in `resume/ledger.txt` (rewritten atomically, as
//! ranges such as `0-57 60`). A kill between the two only costs redoing that state. The final
//! tables are assembled from the parts in state order, so they do not depend on which run,
//! thread or order produced each state. The ledger carries a fingerprint of the experiment's
//! inputs and settings: when it differs, the old parts are stale and are discarded, except
//! those of the upstream stages (detection and tracking) when the upstream fingerprint, of
//! what those stages read, is unchanged ([`Ledger::open_keeping`]).

use crate::io::experiment::ExperimentFolder;
use crate::io::{IoError, atomic_write};
use serde::{Serialize, de::DeserializeOwned};
use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The folder, under an experiment's results, that holds the ledger and the parts.
pub const RESUME_DIR: &str = "resume";
const LEDGER_FILE: &str = "ledger.txt";
const HEADER: &str = "# grainforce resume ledger: the states each stage has finished.\n\
                      # Delete the folder resume/ to run the experiment again from the start.\n";

/// A ledger or part that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LedgerError {
    #[error("{}: line {line}: {message}; delete the folder {RESUME_DIR}/ beside it to run the experiment again from the start", path.display())]
    Corrupt {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: {message}; delete the folder {RESUME_DIR}/ to run the experiment again from the start", path.display())]
    Part { path: PathBuf, message: String },
    #[error(transparent)]
    Io(#[from] IoError),
}

/// What is finished: the fingerprint it belongs to (and the upstream one, see
/// [`Ledger::open_keeping`]) and, per stage, the states.
#[derive(Debug, Clone, PartialEq, Default)]
struct Done {
    fingerprint: String,
    upstream: Option<String>,
    stages: BTreeMap<String, BTreeSet<usize>>,
}

/// Stages whose finished states depend on part of the inputs only, and that part's
/// fingerprint: they are kept when only the rest changed.
#[derive(Debug, Clone, Copy)]
pub struct Upstream<'a> {
    pub fingerprint: &'a str,
    pub stages: &'a [&'a str],
}

/// The resume ledger of one experiment; shareable between threads.
pub struct Ledger {
    dir: PathBuf,
    done: Mutex<Done>,
    resumed: usize,
    afresh: bool,
}

impl Ledger {
    /// Open the ledger of the experiment results folder `dir` for inputs and settings with
    /// this fingerprint. A missing ledger or one of another fingerprint starts empty (and the
    /// stale parts are removed); temporaries left by a killed run are removed.
    pub fn open(dir: &Path, fingerprint: &str) -> Result<Ledger, LedgerError> {
        Self::open_keeping(dir, fingerprint, None)
    }

    /// [`Ledger::open`], except that when the fingerprint differs but the previous ledger had
    /// the same `upstream` fingerprint, the upstream stages' finished states and parts are
    /// kept (detection and tracking when only force or report settings changed).
    pub fn open_keeping(
        dir: &Path,
        fingerprint: &str,
        upstream: Option<Upstream>,
    ) -> Result<Ledger, LedgerError> {
        let resume = dir.join(RESUME_DIR);
        let path = resume.join(LEDGER_FILE);
        let previous = match fs::read_to_string(&path) {
            Ok(text) => Some(parse(&path, &text)?),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(IoError::io(&path, e).into()),
        };
        let afresh = !matches!(&previous, Some(d) if d.fingerprint == fingerprint);
        let done = match previous {
            Some(d) if d.fingerprint == fingerprint => d,
            previous => {
                let kept = match (previous, upstream) {
                    (Some(d), Some(u)) if d.upstream.as_deref() == Some(u.fingerprint) => d
                        .stages
                        .into_iter()
                        .filter(|(stage, _)| u.stages.contains(&stage.as_str()))
                        .collect(),
                    _ => BTreeMap::new(),
                };
                remove_parts_except(&resume, &kept)?;
                let done = Done {
                    fingerprint: fingerprint.to_string(),
                    upstream: upstream.map(|u| u.fingerprint.to_string()),
                    stages: kept,
                };
                if !done.stages.is_empty() {
                    // the kept parts stay listed if the run is killed before finishing more
                    let text = render(&done);
                    atomic_write(&path, |w| w.write_all(text.as_bytes()))?;
                }
                done
            }
        };
        remove_stale_temporaries(dir)?;
        let resumed = done.stages.values().map(BTreeSet::len).sum();
        Ok(Ledger {
            dir: dir.to_path_buf(),
            done: Mutex::new(done),
            resumed,
            afresh,
        })
    }

    /// Whether this run starts afresh: no ledger was found, or one of other inputs or
    /// settings (whose results, if any are still in the folder, are then stale).
    pub fn afresh(&self) -> bool {
        self.afresh
    }

    /// How many (stage, state) pairs were already finished when the ledger was opened.
    pub fn resumed(&self) -> usize {
        self.resumed
    }

    pub fn is_done(&self, stage: &str, state: usize) -> bool {
        let done = self.done.lock().expect("ledger lock");
        done.stages.get(stage).is_some_and(|s| s.contains(&state))
    }

    /// The states of `states` that `stage` has not finished, in the given order.
    pub fn pending(&self, stage: &str, states: impl IntoIterator<Item = usize>) -> Vec<usize> {
        states
            .into_iter()
            .filter(|&s| !self.is_done(stage, s))
            .collect()
    }

    /// The part file of a stage's state.
    pub fn part_path(&self, stage: &str, state: usize) -> PathBuf {
        check_stage(stage);
        self.dir
            .join(RESUME_DIR)
            .join(stage)
            .join(format!("{state:08}.csv"))
    }

    /// Finish a state: write its rows as the stage's part (CSV without header), then record it.
    pub fn finish_rows<T: Serialize>(
        &self,
        stage: &str,
        state: usize,
        rows: &[T],
    ) -> Result<(), LedgerError> {
        let path = self.part_path(stage, state);
        atomic_write(&path, |w| {
            let mut out = csv::WriterBuilder::new().has_headers(false).from_writer(w);
            for r in rows {
                out.serialize(r).map_err(std::io::Error::other)?;
            }
            out.flush()
        })?;
        self.mark(stage, state)
    }

    /// Record a state finished by a stage whose output is not a part (a plot, say).
    pub fn mark(&self, stage: &str, state: usize) -> Result<(), LedgerError> {
        check_stage(stage);
        let mut done = self.done.lock().expect("ledger lock");
        done.stages
            .entry(stage.to_string())
            .or_default()
            .insert(state);
        let text = render(&done);
        let path = self.dir.join(RESUME_DIR).join(LEDGER_FILE);
        atomic_write(&path, |w| w.write_all(text.as_bytes()))?;
        Ok(())
    }

    /// The rows a stage wrote for a finished state (for example to resume a sequential stage
    /// from the last state it finished).
    pub fn read_rows<T: DeserializeOwned>(
        &self,
        stage: &str,
        state: usize,
    ) -> Result<Vec<T>, LedgerError> {
        let path = self.part_path(stage, state);
        let mut rdr = self.part_reader(stage, state, &path)?;
        rdr.deserialize()
            .map(|r| r.map_err(|e| part_error(&path, e)))
            .collect()
    }

    fn part_reader(
        &self,
        stage: &str,
        state: usize,
        path: &Path,
    ) -> Result<csv::Reader<fs::File>, LedgerError> {
        if !self.is_done(stage, state) {
            return Err(LedgerError::Part {
                path: path.to_path_buf(),
                message: format!("stage {stage} has not finished state {state}"),
            });
        }
        csv::ReaderBuilder::new()
            .has_headers(false)
            .from_path(path)
            .map_err(|e| part_error(path, e))
    }

    /// Write the table `out` (with header) from a stage's parts of `states`, in that order,
    /// streaming one part at a time.
    pub fn assemble_rows<T: Serialize + DeserializeOwned>(
        &self,
        stage: &str,
        states: &[usize],
        out: &Path,
    ) -> Result<(), LedgerError> {
        let mut failure = None;
        let written = atomic_write(out, |w| {
            let mut table = csv::Writer::from_writer(w);
            for &s in states {
                let path = self.part_path(stage, s);
                let rows = match self.part_reader(stage, s, &path) {
                    Ok(r) => r,
                    Err(e) => {
                        failure = Some(e);
                        return Err(std::io::Error::other("a part is missing"));
                    }
                };
                for row in rows.into_deserialize::<T>() {
                    let row = match row {
                        Ok(r) => r,
                        Err(e) => {
                            failure = Some(part_error(&path, e));
                            return Err(std::io::Error::other("a part is unreadable"));
                        }
                    };
                    table.serialize(row).map_err(std::io::Error::other)?;
                }
            }
            table.flush()
        });
        match (failure, written) {
            (Some(e), _) => Err(e),
            (None, r) => Ok(r?),
        }
    }
}

fn part_error(path: &Path, e: csv::Error) -> LedgerError {
    LedgerError::Part {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Stage names become folder names and ledger words.
fn check_stage(stage: &str) {
    assert!(
        !stage.is_empty()
            && stage
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_'),
        "stage names are [a-z0-9_]+, got {stage:?}"
    );
}

/// A fingerprint of an experiment's inputs and settings (FNV-1a 64 over the parts, each
/// preceded by its length), stable across runs, platforms and compiler versions.
pub fn fingerprint(parts: &[&[u8]]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for p in parts {
        eat(&(p.len() as u64).to_le_bytes());
        eat(p);
    }
    format!("{h:016x}")
}

/// The fingerprint of an experiment's run: the resume format, its resolved configuration
/// (`settings`: all of it, or only the part some stages read), its machine.csv, and the name,
/// size and modification time of each picture and of each kinematics file read instead of them
/// (`inputs`: a grains_csv, TRACKER's dic_out files), so a file replaced or touched makes the
/// old results stale without reading 80-Mpixel files.
pub fn experiment_fingerprint(
    settings: &str,
    folder: &ExperimentFolder,
    inputs: &[PathBuf],
) -> Result<String, IoError> {
    let machine = fs::read(&folder.machine_csv).map_err(|e| IoError::io(&folder.machine_csv, e))?;
    let mut files = Vec::new();
    for p in folder.pictures.iter().chain(inputs) {
        let meta = fs::metadata(p).map_err(|e| IoError::io(p, e))?;
        let modified = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        files.push(format!("{}\t{}\t{modified}\n", p.display(), meta.len()));
    }
    let files = files.concat();
    Ok(fingerprint(&[
        RESUME_FORMAT.as_bytes(),
        settings.as_bytes(),
        &machine,
        files.as_bytes(),
    ]))
}

/// The layout of the parts under `resume/`; a change of it makes older parts stale, so a
/// results folder written by an older grainforce is recomputed instead of misread. Bump it
/// whenever a part's columns change.
const RESUME_FORMAT: &str = "resume format 2: tracking per state, CDM parts with spreads";

/// `0-57 60 62-64`.
fn ranges(states: &BTreeSet<usize>) -> String {
    let mut words = Vec::new();
    let mut it = states.iter().copied().peekable();
    while let Some(first) = it.next() {
        let mut last = first;
        while it.peek() == Some(&(last + 1)) {
            last += 1;
            it.next();
        }
        words.push(if last == first {
            first.to_string()
        } else {
            format!("{first}-{last}")
        });
    }
    words.join(" ")
}

/// Empty `resume/` of everything but the parts of the `kept` stages.
fn remove_parts_except(
    resume: &Path,
    kept: &BTreeMap<String, BTreeSet<usize>>,
) -> Result<(), IoError> {
    let Ok(entries) = fs::read_dir(resume) else {
        return Ok(());
    };
    for entry in entries {
        let path = entry.map_err(|e| IoError::io(resume, e))?.path();
        let keep = path.is_dir()
            && path
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| kept.contains_key(n));
        if keep {
            continue;
        }
        let removed = if path.is_dir() {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        };
        removed.map_err(|e| IoError::io(&path, e))?;
    }
    Ok(())
}

fn render(done: &Done) -> String {
    let mut text = format!("{HEADER}fingerprint {}\n", done.fingerprint);
    if let Some(u) = &done.upstream {
        text.push_str(&format!("upstream {u}\n"));
    }
    for (stage, states) in &done.stages {
        text.push_str(&format!("stage {stage} {}\n", ranges(states)));
    }
    text
}

fn parse(path: &Path, text: &str) -> Result<Done, LedgerError> {
    let mut done = Done::default();
    for (k, line) in text.lines().enumerate() {
        let corrupt = |message: String| LedgerError::Corrupt {
            path: path.to_path_buf(),
            line: k + 1,
            message,
        };
        let mut words = line.split_whitespace();
        match words.next() {
            None => {}
            Some(w) if w.starts_with('#') => {}
            Some("fingerprint") => {
                done.fingerprint = words.next().unwrap_or_default().to_string();
            }
            Some("upstream") => {
                done.upstream = words.next().map(str::to_string);
            }
            Some("stage") => {
                let stage = words
                    .next()
                    .ok_or_else(|| corrupt("a stage line without a stage".into()))?;
                let set = done.stages.entry(stage.to_string()).or_default();
                for w in words {
                    let (a, b) = w.split_once('-').unwrap_or((w, w));
                    match (a.parse::<usize>(), b.parse::<usize>()) {
                        (Ok(a), Ok(b)) if a <= b => set.extend(a..=b),
                        _ => return Err(corrupt(format!("`{w}` is not a state or a range"))),
                    }
                }
            }
            Some(w) => return Err(corrupt(format!("unknown entry `{w}`"))),
        }
    }
    if done.fingerprint.is_empty() {
        return Err(LedgerError::Corrupt {
            path: path.to_path_buf(),
            line: 1,
            message: "no fingerprint line".into(),
        });
    }
    Ok(done)
}

/// Remove the temporaries ([`atomic_write`]'s `.<name>.<pid>.tmp`) that a killed run of
/// another process left under `dir`.
fn remove_stale_temporaries(dir: &Path) -> Result<(), LedgerError> {
    let Ok(entries) = fs::read_dir(dir) else {
        return Ok(());
    };
    let ours = format!(".{}.tmp", std::process::id());
    for entry in entries {
        let path = entry.map_err(|e| IoError::io(dir, e))?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if path.is_dir() {
            remove_stale_temporaries(&path)?;
        } else if is_temporary(&name) && !name.ends_with(&ours) {
            fs::remove_file(&path).map_err(|e| IoError::io(&path, e))?;
        }
    }
    Ok(())
}

fn is_temporary(name: &str) -> bool {
    let Some(stem) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
        return false;
    };
    stem.rsplit_once('.')
        .is_some_and(|(_, pid)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Row {
        state: usize,
        grain: usize,
        x_m: f64,
        note: Option<f64>,
    }

    /// A deterministic stage: state s has s % 3 rows (so some states have none).
    fn compute(state: usize) -> Vec<Row> {
        (0..state % 3)
            .map(|g| Row {
                state,
                grain: g,
                x_m: (state as f64 * 0.1 + g as f64).sin() / 3.0,
                note: (g == 1).then_some(1e-300),
            })
            .collect()
    }

    /// Run the stage over `states` on the ledger, stopping (as a kill would) after `stop` states.
    fn run(dir: &Path, fp: &str, states: &[usize], stop: Option<usize>) -> Ledger {
        let ledger = Ledger::open(dir, fp).unwrap();
        for (n, s) in ledger
            .pending("grains", states.iter().copied())
            .into_iter()
            .enumerate()
        {
            if Some(n) == stop {
                break;
            }
            ledger.finish_rows("grains", s, &compute(s)).unwrap();
        }
        ledger
    }

    #[test]
    fn a_killed_run_resumes_and_ends_with_the_same_files() {
        let states: Vec<usize> = (0..12).collect();
        let clean = tempfile::tempdir().unwrap();
        let l = run(clean.path(), "fp1", &states, None);
        l.assemble_rows::<Row>("grains", &states, &clean.path().join("grains.csv"))
            .unwrap();

        let killed = tempfile::tempdir().unwrap();
        let l = run(killed.path(), "fp1", &states, Some(5));
        assert_eq!(l.pending("grains", 0..12), (5..12).collect::<Vec<_>>());
        drop(l);
        // What a kill can leave: a temporary of another process, and a part written whose
        // state was not yet recorded (garbage here: it must be overwritten).
        let stray = killed
            .path()
            .join("resume/grains/.00000005.csv.999999999.tmp");
        fs::write(&stray, b"half").unwrap();
        fs::write(
            killed.path().join("resume/grains/00000005.csv"),
            b"garbage\n",
        )
        .unwrap();
        let l = run(killed.path(), "fp1", &states, None);
        assert_eq!(l.resumed(), 5);
        assert!(!stray.exists());
        l.assemble_rows::<Row>("grains", &states, &killed.path().join("grains.csv"))
            .unwrap();

        let a = fs::read(clean.path().join("grains.csv")).unwrap();
        let b = fs::read(killed.path().join("grains.csv")).unwrap();
        assert_eq!(a, b);
        assert!(
            String::from_utf8(a)
                .unwrap()
                .starts_with("state,grain,x_m,note\n")
        );
        assert_eq!(l.read_rows::<Row>("grains", 7).unwrap(), compute(7));
        let ledger = fs::read_to_string(killed.path().join("resume/ledger.txt")).unwrap();
        assert!(ledger.contains("stage grains 0-11\n"), "{ledger}");
    }

    #[test]
    fn upstream_stages_survive_a_change_downstream_only() {
        let dir = tempfile::tempdir().unwrap();
        fn up(fingerprint: &str) -> Option<Upstream<'_>> {
            Some(Upstream {
                fingerprint,
                stages: &["grains"],
            })
        }
        let finish_both = |fp: &str, u: &str| {
            let l = Ledger::open_keeping(dir.path(), fp, up(u)).unwrap();
            for s in 0..3 {
                l.finish_rows("grains", s, &compute(s)).unwrap();
                l.finish_rows("forces", s, &compute(s)).unwrap();
            }
        };
        finish_both("all1", "up1");
        // the forces' settings changed: the grains are kept, the forces redone
        let l = Ledger::open_keeping(dir.path(), "all2", up("up1")).unwrap();
        assert!(l.afresh());
        assert_eq!(l.resumed(), 3);
        assert!(l.pending("grains", 0..3).is_empty());
        assert_eq!(l.pending("forces", 0..3), vec![0, 1, 2]);
        assert!(!l.part_path("forces", 1).exists());
        assert_eq!(l.read_rows::<Row>("grains", 1).unwrap(), compute(1));
        drop(l);
        // killed before finishing anything more: the kept states are still listed
        let l = Ledger::open_keeping(dir.path(), "all2", up("up1")).unwrap();
        assert!(!l.afresh());
        assert_eq!(l.resumed(), 3);
        drop(l);
        // the upstream inputs changed too: nothing is kept
        let l = Ledger::open_keeping(dir.path(), "all3", up("up2")).unwrap();
        assert_eq!(l.resumed(), 0);
        assert!(!l.part_path("grains", 1).exists());
    }

    #[test]
    fn another_fingerprint_discards_stale_parts() {
        let dir = tempfile::tempdir().unwrap();
        run(dir.path(), "old", &[0, 1, 2], None);
        let l = Ledger::open(dir.path(), "new").unwrap();
        assert_eq!(l.resumed(), 0);
        assert_eq!(l.pending("grains", 0..3), vec![0, 1, 2]);
        assert!(!l.part_path("grains", 1).exists());
        let err = l.read_rows::<Row>("grains", 1).unwrap_err().to_string();
        assert!(err.contains("has not finished state 1"), "{err}");
        let err = l
            .assemble_rows::<Row>("grains", &[0], &dir.path().join("g.csv"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("00000000.csv"), "{err}");
        assert!(
            !dir.path().join("g.csv").exists(),
            "no table from missing parts"
        );
    }

    #[test]
    fn ledger_text_round_trips_and_corruption_names_the_line() {
        let mut done = Done {
            fingerprint: "abc".into(),
            upstream: Some("up".into()),
            stages: BTreeMap::new(),
        };
        done.stages
            .insert("track".into(), [0, 1, 2, 3, 7, 9, 10].into());
        done.stages.insert("cdm".into(), BTreeSet::new());
        let text = render(&done);
        assert!(text.contains("stage track 0-3 7 9-10\n"));
        assert_eq!(parse(Path::new("l"), &text).unwrap(), done);
        let bad = text.replace("9-10", "10-9");
        let err = parse(Path::new("/r/ledger.txt"), &bad)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/r/ledger.txt: line 6") && err.contains("10-9"),
            "{err}"
        );
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir_all(dir.path().join("resume")).unwrap();
        fs::write(dir.path().join("resume/ledger.txt"), "stage x 1\n").unwrap();
        assert!(Ledger::open(dir.path(), "f").is_err());
    }

    #[test]
    fn finishing_from_many_threads_records_every_state() {
        use rayon::prelude::*;
        let dir = tempfile::tempdir().unwrap();
        let l = Ledger::open(dir.path(), "f").unwrap();
        (0..64usize)
            .into_par_iter()
            .for_each(|s| l.finish_rows("cdm", s, &compute(s)).unwrap());
        let again = Ledger::open(dir.path(), "f").unwrap();
        assert_eq!(again.resumed(), 64);
        assert!(again.pending("cdm", 0..64).is_empty());
    }

    #[test]
    fn the_experiment_fingerprint_follows_settings_machine_data_pictures_and_inputs() {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join("images")).unwrap();
        fs::write(dir.path().join("images/a.png"), b"one").unwrap();
        let machine = "image,time_s,sigma_xx_pa,sigma_yy_pa,x_left_m,x_right_m,y_bottom_m,y_top_m\n\
                       a.png,0,1,1,0,1,0,1\n";
        fs::write(dir.path().join("machine.csv"), machine).unwrap();
        let folder = ExperimentFolder::open(dir.path()).unwrap();
        let f0 = experiment_fingerprint("cfg", &folder, &[]).unwrap();
        assert_eq!(experiment_fingerprint("cfg", &folder, &[]).unwrap(), f0);
        assert_ne!(experiment_fingerprint("cfg2", &folder, &[]).unwrap(), f0);
        fs::write(
            dir.path().join("machine.csv"),
            machine.replace(",0,1,1,", ",0,2,1,"),
        )
        .unwrap();
        let f1 = experiment_fingerprint("cfg", &folder, &[]).unwrap();
        assert_ne!(f1, f0);
        fs::write(dir.path().join("images/a.png"), b"longer").unwrap();
        let f2 = experiment_fingerprint("cfg", &folder, &[]).unwrap();
        assert_ne!(f2, f1);
        let grains = dir.path().join("grains.csv");
        fs::write(&grains, b"state,grain\n").unwrap();
        let f3 = experiment_fingerprint("cfg", &folder, std::slice::from_ref(&grains)).unwrap();
        assert_ne!(f3, f2);
        fs::write(&grains, b"state,grain\n0,0\n").unwrap();
        assert_ne!(
            experiment_fingerprint("cfg", &folder, std::slice::from_ref(&grains)).unwrap(),
            f3
        );
    }

    #[test]
    fn fingerprints_and_temporary_names() {
        assert_eq!(fingerprint(&[]), "cbf29ce484222325");
        assert_ne!(fingerprint(&[b"ab", b"c"]), fingerprint(&[b"a", b"bc"]));
        assert!(is_temporary(".grains.csv.1234.tmp"));
        assert!(
            !is_temporary("grains.csv") && !is_temporary(".x.tmp") && !is_temporary(".a.b.tmp")
        );
    }
}
