//! Tests of the sampler against problems with known answers, reproducibility, storage and
//! diagnostics. Run in release-like mode (`[profile.test] opt-level = 2`); every test here
//! takes well under a few seconds; the slow ones are `#[ignore]`d with a note.

mod diagnostics_known;
mod driver;
mod harness;
mod reference;
mod reproducibility;
mod stop_rule;
mod storage_layout;
