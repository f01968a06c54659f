//! Reading a pipeline run's tables in the tests that run it on rendered pictures: a column of
//! `states.csv` or `score.csv`, CDM's rows of a score, a mean.

use std::path::Path;

/// The values of column `name` of a CSV table, on the rows that `keep` accepts.
pub fn column_where(
    path: &Path,
    name: &str,
    keep: impl Fn(&csv::StringRecord) -> bool,
) -> Vec<String> {
    let mut rdr = csv::Reader::from_path(path).unwrap();
    let col = rdr.headers().unwrap().iter().position(|x| x == name);
    let col = col.unwrap_or_else(|| panic!("{} has no column {name}", path.display()));
    rdr.records()
        .map(|r| r.unwrap())
        .filter(|r| keep(r))
        .map(|r| r[col].to_string())
        .collect()
}

pub fn column(path: &Path, name: &str) -> Vec<String> {
    column_where(path, name, |_| true)
}

/// A score.csv column on CDM's rows (method is its second column).
pub fn cdm_score(path: &Path, name: &str) -> Vec<String> {
    column_where(path, name, |r| &r[1] == "cdm")
}

pub fn mean(v: &[String]) -> f64 {
    v.iter().map(|x| x.parse::<f64>().unwrap()).sum::<f64>() / v.len() as f64
}
