//! The integration tests, one module per file of `tests/`, built as one test binary. As 23
//! binaries, each compiled and linked against the whole crate, they took 36 s of wall clock
//! (70 CPU-s) to build after the library; as one, 13 s (one release build each, 2026-12-23).
//!
//! One group: `cargo test --release --test integration cdm_scenes::`.

mod cdm_support;
mod pipeline_support;
mod track_scenes;

mod cdm_elastic;
mod cdm_overlaps;
mod cdm_scenes;
mod cdm_uncertainty;
mod cem_md;
mod cli_bad_input;
mod detect_average;
mod detect_sample;
mod pipeline_dic_out;
mod pipeline_jpeg;
mod pipeline_lens;
mod pipeline_lighting;
mod pipeline_lost;
mod pipeline_resume;
mod pipeline_walls;
mod sample_run;
mod synth_config;
mod synth_run;
mod synth_static;
mod track_accuracy;
mod track_failures;
mod track_sequence;
mod validate_cdm;
mod validate_cem;
mod validate_pixels;
mod validate_track;
