//! An experiment folder on disk (DESIGN.md section 2b): `images/`, one picture per state, and
//! `machine.csv`, one row per picture.
//!
//! Pictures are ordered by the natural sort of their file names (IMG_2.tif before IMG_10.tif),
//! which is the order of the states. Every picture must have its machine row (matched by the
//! `image` column), every number must be finite, time must increase from state to state and
//! the walls must enclose a positive area; each violation is an error naming the file, the row
//! and what to do, before any work starts.

use super::IoError;
use super::tables::{MachineRow, read_csv};
use std::cmp::Ordering;
use std::path::{Path, PathBuf};

/// File extensions taken as pictures (case-insensitive).
pub const PICTURE_EXTENSIONS: [&str; 5] = ["png", "tif", "tiff", "jpg", "jpeg"];

/// An experiment folder that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{}: the experiment folder does not exist; check `folder` in the campaign file", .0.display())]
    NoFolder(PathBuf),
    #[error("{}: not found; an experiment folder holds images/ (one picture per state) and machine.csv (one row per picture)", .0.display())]
    Missing(PathBuf),
    #[error("{}: no pictures (.png, .tif, .tiff, .jpg, .jpeg); put one picture per state there", .0.display())]
    NoPictures(PathBuf),
    #[error("{}: line {line}: {message}", path.display())]
    Row {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: no row for picture {picture}; add one (the `image` column holds the file name)", path.display())]
    MissingRow { path: PathBuf, picture: String },
    #[error(transparent)]
    Io(#[from] IoError),
}

/// A validated experiment folder: the states in order, each with its machine row.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentFolder {
    pub folder: PathBuf,
    pub machine_csv: PathBuf,
    /// One picture per state, naturally sorted; empty when opened without pictures.
    pub pictures: Vec<PathBuf>,
    /// The machine row of each state.
    pub machine: Vec<MachineRow>,
}

impl ExperimentFolder {
    /// Open a folder whose pipeline starts from pictures: states are the pictures of
    /// `images/` in natural order, each matched to its `machine.csv` row.
    pub fn open(folder: &Path) -> Result<ExperimentFolder, ExperimentError> {
        let machine_csv = check_layout(folder)?;
        let pictures = list_pictures(&folder.join("images"))?;
        let rows = read_machine(&machine_csv)?;
        let order = match_rows(&machine_csv, &pictures, &rows)?;
        let machine: Vec<MachineRow> = order.iter().map(|&k| rows[k].clone()).collect();
        check_time(&machine_csv, &machine, |k| order[k] + 2)?;
        Ok(ExperimentFolder {
            folder: folder.to_path_buf(),
            machine_csv,
            pictures,
            machine,
        })
    }

    /// Open a folder whose kinematics or geometry come from elsewhere: states are the rows of
    /// `machine.csv` in file order; `images/` is not needed.
    pub fn open_without_pictures(folder: &Path) -> Result<ExperimentFolder, ExperimentError> {
        if !folder.is_dir() {
            return Err(ExperimentError::NoFolder(folder.to_path_buf()));
        }
        let machine_csv = folder.join("machine.csv");
        if !machine_csv.is_file() {
            return Err(ExperimentError::Missing(machine_csv));
        }
        let machine = read_machine(&machine_csv)?;
        check_time(&machine_csv, &machine, |k| k + 2)?;
        Ok(ExperimentFolder {
            folder: folder.to_path_buf(),
            machine_csv,
            pictures: Vec::new(),
            machine,
        })
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.machine.len()
    }

    pub fn is_empty(&self) -> bool {
        self.machine.is_empty()
    }
}

fn check_layout(folder: &Path) -> Result<PathBuf, ExperimentError> {
    if !folder.is_dir() {
        return Err(ExperimentError::NoFolder(folder.to_path_buf()));
    }
    let images = folder.join("images");
    if !images.is_dir() {
        return Err(ExperimentError::Missing(images));
    }
    let machine_csv = folder.join("machine.csv");
    if !machine_csv.is_file() {
        return Err(ExperimentError::Missing(machine_csv));
    }
    Ok(machine_csv)
}

/// The pictures of a folder (by extension, hidden files skipped), in natural order.
pub fn list_pictures(images: &Path) -> Result<Vec<PathBuf>, ExperimentError> {
    let entries = std::fs::read_dir(images).map_err(|e| IoError::io(images, e))?;
    let mut pictures = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| IoError::io(images, e))?.path();
        if path.is_file() && is_picture(&path) {
            pictures.push(path);
        }
    }
    if pictures.is_empty() {
        return Err(ExperimentError::NoPictures(images.to_path_buf()));
    }
    pictures.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));
    Ok(pictures)
}

fn is_picture(path: &Path) -> bool {
    let hidden = file_name(path).starts_with('.');
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    !hidden && ext.is_some_and(|e| PICTURE_EXTENSIONS.contains(&e.as_str()))
}

/// The file name of a path as text (lossy for non-UTF-8 names).
pub fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Read machine.csv and check each row on its own: finite numbers, walls enclosing an area,
/// no picture named twice.
pub fn read_machine(path: &Path) -> Result<Vec<MachineRow>, ExperimentError> {
    let rows: Vec<MachineRow> = read_csv(path)?;
    for (k, r) in rows.iter().enumerate() {
        let row_error = |message: String| ExperimentError::Row {
            path: path.to_path_buf(),
            line: k + 2,
            message,
        };
        if let Some((col, v)) = numbers(r).into_iter().find(|(_, v)| !v.is_finite()) {
            return Err(row_error(format!(
                "{col} = {v} in the row of {}; every number must be finite",
                r.image
            )));
        }
        if r.x_right_m <= r.x_left_m || r.y_top_m <= r.y_bottom_m {
            return Err(row_error(format!(
                "the walls of {} enclose no area (need x_left_m < x_right_m and y_bottom_m < y_top_m)",
                r.image
            )));
        }
        if rows[..k].iter().any(|p| p.image == r.image) {
            return Err(row_error(format!(
                "{} has a second row; keep one row per picture",
                r.image
            )));
        }
    }
    Ok(rows)
}

fn numbers(r: &MachineRow) -> [(&'static str, f64); 7] {
    [
        ("time_s", r.time_s),
        ("sigma_xx_pa", r.sigma_xx_pa),
        ("sigma_yy_pa", r.sigma_yy_pa),
        ("x_left_m", r.x_left_m),
        ("x_right_m", r.x_right_m),
        ("y_bottom_m", r.y_bottom_m),
        ("y_top_m", r.y_top_m),
    ]
}

/// The index in `rows` of each picture's row, in picture order; every picture needs a row,
/// and every row its picture.
fn match_rows(
    path: &Path,
    pictures: &[PathBuf],
    rows: &[MachineRow],
) -> Result<Vec<usize>, ExperimentError> {
    let names: Vec<String> = pictures.iter().map(|p| file_name(p)).collect();
    if let Some((k, r)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| !names.contains(&r.image))
    {
        let images = pictures.first().and_then(|p| p.parent());
        let message = if images.is_some_and(|d| d.join(&r.image).is_file()) {
            format!(
                "{} is in images/ but is not a picture grainforce reads (.{}, any case, not \
                 hidden); convert it (to 16-bit TIFF to keep a raw file's depth)",
                r.image,
                PICTURE_EXTENSIONS.join(", .")
            )
        } else {
            format!(
                "{} is not in images/; restore the picture or remove the row",
                r.image
            )
        };
        return Err(ExperimentError::Row {
            path: path.to_path_buf(),
            line: k + 2,
            message,
        });
    }
    names
        .iter()
        .map(|n| {
            rows.iter()
                .position(|r| &r.image == n)
                .ok_or_else(|| ExperimentError::MissingRow {
                    path: path.to_path_buf(),
                    picture: n.clone(),
                })
        })
        .collect()
}

/// Time must increase from state to state; `line` gives the file line of state k.
fn check_time(
    path: &Path,
    rows: &[MachineRow],
    line: impl Fn(usize) -> usize,
) -> Result<(), ExperimentError> {
    for k in 1..rows.len() {
        let (a, b) = (&rows[k - 1], &rows[k]);
        if b.time_s <= a.time_s {
            return Err(ExperimentError::Row {
                path: path.to_path_buf(),
                line: line(k),
                message: format!(
                    "time_s = {} of {} is not after {} of {}, the state before it; \
                     pictures are ordered by natural sort of their names",
                    b.time_s, b.image, a.time_s, a.image
                ),
            });
        }
    }
    Ok(())
}

/// Natural order of names: runs of ASCII digits compare as numbers (of any length), other
/// runs byte by byte, a number before text at the same place; names equal in that order
/// fall back to plain byte order (so IMG_02 < IMG_2), which keeps the order total.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        let (cx, rx) = split_run(x);
        let (cy, ry) = split_run(y);
        let ord = match (cx.first(), cy.first()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => Ordering::Less,
            (Some(_), None) => Ordering::Greater,
            (Some(p), Some(q)) => match (p.is_ascii_digit(), q.is_ascii_digit()) {
                (true, true) => cmp_digits(cx, cy),
                (true, false) => Ordering::Less,
                (false, true) => Ordering::Greater,
                (false, false) => cx.cmp(cy),
            },
        };
        if ord != Ordering::Equal {
            return ord;
        }
        (x, y) = (rx, ry);
    }
}

/// The leading run of digits or of non-digits, and the rest.
fn split_run(s: &[u8]) -> (&[u8], &[u8]) {
    let Some(first) = s.first() else {
        return (s, s);
    };
    let digit = first.is_ascii_digit();
    let n = s
        .iter()
        .position(|c| c.is_ascii_digit() != digit)
        .unwrap_or(s.len());
    s.split_at(n)
}

/// Compare two digit runs as numbers without parsing: strip leading zeros, then the longer is
/// larger, then digit by digit.
fn cmp_digits(a: &[u8], b: &[u8]) -> Ordering {
    let strip = |s: &[u8]| -> usize { s.iter().take_while(|&&c| c == b'0').count() };
    let (a, b) = (&a[strip(a)..], &b[strip(b)..]);
    a.len().cmp(&b.len()).then_with(|| a.cmp(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::fs;

    /// The reference: names as token lists (numbers parsed, text owned), derived order.
    #[derive(PartialEq, Eq, PartialOrd, Ord, Debug)]
    enum Tok {
        Num(u128),
        Text(String),
    }

    fn tokens(s: &str) -> Vec<Tok> {
        let mut out: Vec<Tok> = Vec::new();
        let mut cur = String::new();
        for c in s.chars() {
            let digit = c.is_ascii_digit();
            if !cur.is_empty() && cur.chars().next().unwrap().is_ascii_digit() != digit {
                out.push(token(&cur));
                cur.clear();
            }
            cur.push(c);
        }
        if !cur.is_empty() {
            out.push(token(&cur));
        }
        out
    }

    fn token(run: &str) -> Tok {
        match run.parse::<u128>() {
            Ok(n) if run.chars().all(|c| c.is_ascii_digit()) => Tok::Num(n),
            _ => Tok::Text(run.to_string()),
        }
    }

    fn naive_cmp(a: &str, b: &str) -> Ordering {
        tokens(a).cmp(&tokens(b)).then_with(|| a.cmp(b))
    }

    proptest! {
        #[test]
        fn natural_order_matches_the_token_reference(
            a in "[a-c_0-9é.]{0,12}",
            b in "[a-c_0-9é.]{0,12}",
        ) {
            prop_assert_eq!(natural_cmp(&a, &b), naive_cmp(&a, &b));
            prop_assert_eq!(natural_cmp(&a, &b), natural_cmp(&b, &a).reverse());
        }

        #[test]
        fn natural_order_on_picture_names(
            n in prop::collection::vec((0u64..100_000, 0usize..3), 1..20),
        ) {
            let mut names: Vec<String> = n.iter().map(|(k, z)| format!("IMG_{}{k}.tif", "0".repeat(*z))).collect();
            let mut reference = names.clone();
            names.sort_by(|a, b| natural_cmp(a, b));
            reference.sort_by(|a, b| naive_cmp(a, b));
            prop_assert_eq!(names, reference);
        }
    }

    #[test]
    fn natural_order_examples() {
        let mut v = vec![
            "IMG_10.tif",
            "IMG_2.tif",
            "IMG_1.tif",
            "img_3.tif",
            "IMG_02.tif",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "IMG_1.tif",
                "IMG_02.tif",
                "IMG_2.tif",
                "IMG_10.tif",
                "img_3.tif"
            ]
        );
        let long = "99999999999999999999999999999999999999999";
        assert_eq!(
            natural_cmp(&format!("a{long}"), &format!("a1{long}")),
            Ordering::Less
        );
    }

    const HEADER: &str =
        "image,time_s,sigma_xx_pa,sigma_yy_pa,x_left_m,x_right_m,y_bottom_m,y_top_m,extra\n";

    fn row(name: &str, t: &str) -> String {
        format!("{name},{t},1e5,2e5,0,0.5,0,0.4,x\n")
    }

    /// A folder with the given pictures (empty files: only names matter here) and machine text.
    fn folder(pictures: &[&str], machine: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join("images")).unwrap();
        for p in pictures {
            fs::write(dir.path().join("images").join(p), b"").unwrap();
        }
        fs::write(dir.path().join("machine.csv"), machine).unwrap();
        dir
    }

    #[test]
    fn opens_in_natural_order_with_rows_matched_by_name() {
        let machine = format!(
            "{HEADER}{}{}{}{}",
            row("IMG_10.tif", "2"),
            row("IMG_2.tif", "1"),
            row("IMG_1.TIF", "0"),
            row("IMG_11.JPG", "3")
        );
        let dir = folder(
            &[
                "IMG_10.tif",
                "IMG_2.tif",
                "IMG_1.TIF",
                "IMG_11.JPG",
                ".hidden.tif",
                "notes.txt",
            ],
            &machine,
        );
        fs::create_dir(dir.path().join("images/sub.png")).unwrap();
        let e = ExperimentFolder::open(dir.path()).unwrap();
        let names: Vec<String> = e.pictures.iter().map(|p| file_name(p)).collect();
        assert_eq!(
            names,
            ["IMG_1.TIF", "IMG_2.tif", "IMG_10.tif", "IMG_11.JPG"]
        );
        let times: Vec<f64> = e.machine.iter().map(|r| r.time_s).collect();
        assert_eq!(times, [0.0, 1.0, 2.0, 3.0]);
        assert_eq!(e.len(), 4);
        let g = ExperimentFolder::open_without_pictures(dir.path());
        assert!(g.is_err(), "file order has time going backwards");
    }

    fn open_err(pictures: &[&str], machine: &str) -> String {
        let dir = folder(pictures, machine);
        let err = ExperimentFolder::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains(&dir.path().display().to_string()), "{err}");
        err
    }

    #[test]
    fn bad_rows_are_errors_naming_the_file_and_row() {
        let ab = ["a.png", "b.png"];
        let err = open_err(&ab, &format!("{HEADER}{}", row("a.png", "0")));
        assert!(
            err.contains("machine.csv") && err.contains("no row for picture b.png"),
            "{err}"
        );
        let err = open_err(
            &ab,
            &format!("{HEADER}{}{}", row("a.png", "0"), row("b.png", "NaN")),
        );
        assert!(
            err.contains("line 3") && err.contains("time_s = NaN"),
            "{err}"
        );
        let err = open_err(
            &ab,
            &format!("{HEADER}{}{}", row("a.png", "inf"), row("b.png", "1")),
        );
        assert!(err.contains("line 2") && err.contains("finite"), "{err}");
        let err = open_err(
            &ab,
            &format!("{HEADER}{}{}", row("b.png", "1"), row("a.png", "1")),
        );
        assert!(err.contains("line 2") && err.contains("not after"), "{err}");
        let err = open_err(
            &ab,
            &format!(
                "{HEADER}{}{}{}",
                row("a.png", "0"),
                row("b.png", "1"),
                row("c.png", "2")
            ),
        );
        assert!(
            err.contains("line 4") && err.contains("c.png is not in images/"),
            "{err}"
        );
        let err = open_err(
            &ab,
            &format!(
                "{HEADER}{}{}{}",
                row("a.png", "0"),
                row("b.png", "1"),
                row("a.png", "2")
            ),
        );
        assert!(
            err.contains("line 4") && err.contains("second row"),
            "{err}"
        );
        let raw = ["a.png", "b.CR2"];
        let err = open_err(
            &raw,
            &format!("{HEADER}{}{}", row("a.png", "0"), row("b.CR2", "1")),
        );
        assert!(
            err.contains("line 3")
                && err.contains("b.CR2 is in images/ but is not a picture")
                && err.contains(".png, .tif, .tiff, .jpg, .jpeg")
                && err.contains("16-bit TIFF"),
            "{err}"
        );
        let walls = "a.png,0,1,1,0.5,0.5,0,1,x\n";
        let err = open_err(&["a.png"], &format!("{HEADER}{walls}"));
        assert!(
            err.contains("line 2") && err.contains("enclose no area"),
            "{err}"
        );
        let err = open_err(&ab, &format!("{HEADER}a.png,zero,1,1,0,1,0,1,x\n"));
        assert!(err.contains("line 2"), "{err}");
    }

    #[test]
    fn missing_and_empty_folders_say_what_to_do() {
        let err = ExperimentFolder::open(Path::new("/no/such/experiment"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/no/such/experiment") && err.contains("does not exist"),
            "{err}"
        );
        let err = open_err(&[], &format!("{HEADER}{}", row("a.png", "0")));
        assert!(
            err.contains("images") && err.contains("no pictures"),
            "{err}"
        );
        let dir = tempfile::tempdir().unwrap();
        let err = ExperimentFolder::open(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("images") && err.contains("one picture per state"),
            "{err}"
        );
        fs::create_dir(dir.path().join("images")).unwrap();
        let err = ExperimentFolder::open(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("machine.csv") && err.contains("not found"),
            "{err}"
        );
    }

    #[test]
    fn without_pictures_states_follow_the_file() {
        let dir = folder(
            &[],
            &format!("{HEADER}{}{}", row("s0", "0"), row("s1", "0.5")),
        );
        fs::remove_dir(dir.path().join("images")).unwrap();
        let e = ExperimentFolder::open_without_pictures(dir.path()).unwrap();
        assert!(e.pictures.is_empty());
        assert_eq!(e.machine[1].image, "s1");
        let err = ExperimentFolder::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("images"), "{err}");
    }
}
