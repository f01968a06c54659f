//! Bad input to `grainforce run`: each case gives one clear error naming the file, a non-zero
//! exit code, and leaves what an earlier run wrote intact.
//!
//! Each case starts from a copy of the shipped sample (pictures, machine.csv) and breaks one
//! thing.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_grainforce");

/// A copy of the sample experiment's pictures and machine.csv (no truth: no scoring).
fn sample_copy(dir: &Path) -> PathBuf {
    let exp = dir.join("exp");
    fs::create_dir_all(exp.join("images")).unwrap();
    fs::copy("sample_images/machine.csv", exp.join("machine.csv")).unwrap();
    for e in fs::read_dir("sample_images/images").unwrap() {
        let p = e.unwrap().path();
        fs::copy(&p, exp.join("images").join(p.file_name().unwrap())).unwrap();
    }
    exp
}

fn campaign(dir: &Path, exp: &Path, extra: &str) -> PathBuf {
    let text = format!(
        "[defaults]\npixel_size_m = 1.6e-4\nkn_guess_n_m = 5e7\nmethods = [\"cem\"]\n\
         cem = {{ normal = \"overlap\" }}\n{extra}\
         [[experiment]]\nname = \"e\"\nfolder = \"{}\"\n",
        exp.display()
    );
    let path = dir.join("campaign.toml");
    fs::write(&path, text).unwrap();
    path
}

/// Run and return (exit code, stdout + stderr).
fn run(campaign: &Path, out: &Path) -> (Option<i32>, String) {
    let o = Command::new(BIN)
        .args(["run", "--quiet"])
        .arg(campaign)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.code(), text)
}

/// Break the experiment after a good run, run again into the same folder, and check the
/// error names `needle` and the earlier results are untouched.
fn fails_naming(break_it: impl FnOnce(&Path), needle: &str) {
    let dir = tempfile::tempdir().unwrap();
    let exp = sample_copy(dir.path());
    let c = campaign(dir.path(), &exp, "");
    let out = dir.path().join("out");
    let (code, text) = run(&c, &out);
    assert_eq!(code, Some(0), "{text}");
    let before = fs::read(out.join("e/grains.csv")).unwrap();
    break_it(&exp);
    let (code, text) = run(&c, &out);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("e: FAILED"), "{text}");
    assert!(
        text.contains(needle),
        "error does not name {needle}: {text}"
    );
    assert_eq!(fs::read(out.join("e/grains.csv")).unwrap(), before);
}

#[test]
fn truncated_picture_is_named() {
    fails_naming(
        |exp| {
            let p = exp.join("images/IMG_0003.png");
            let bytes = fs::read(&p).unwrap();
            fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
        },
        "IMG_0003.png",
    );
}

#[test]
fn picture_of_another_size_is_named() {
    fails_naming(
        |exp| {
            let small = image::GrayImage::from_pixel(64, 48, image::Luma([128]));
            small.save(exp.join("images/IMG_0004.png")).unwrap();
        },
        "IMG_0004.png",
    );
}

#[test]
fn missing_machine_row_is_named() {
    fails_naming(
        |exp| {
            let p = exp.join("machine.csv");
            let text = fs::read_to_string(&p).unwrap();
            let kept: Vec<&str> = text
                .lines()
                .filter(|l| !l.starts_with("IMG_0005"))
                .collect();
            fs::write(&p, kept.join("\n") + "\n").unwrap();
        },
        "IMG_0005",
    );
}

#[test]
fn empty_image_folder_and_missing_path_are_named() {
    fails_naming(
        |exp| {
            for e in fs::read_dir(exp.join("images")).unwrap() {
                fs::remove_file(e.unwrap().path()).unwrap();
            }
        },
        "images",
    );
    let dir = tempfile::tempdir().unwrap();
    let c = campaign(dir.path(), Path::new("/no/such/experiment"), "");
    let (code, text) = run(&c, &dir.path().join("out"));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("/no/such/experiment"), "{text}");
}

#[test]
fn malformed_campaign_names_the_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let exp = sample_copy(dir.path());
    let c = campaign(
        dir.path(),
        &exp,
        "[defaults.tracking]\npattern_ratoi = 0.8\n",
    );
    let (code, text) = run(&c, &dir.path().join("out"));
    assert_ne!(code, Some(0), "{text}");
    assert!(text.contains("campaign.toml"), "{text}");
    assert!(text.contains("pattern_ratoi"), "{text}");
    assert!(text.contains("line 7"), "{text}");
}
