#![no_main]
//! Recorded robot data (`visor dataset import FILE.csv`) for the puma560: a dataset that
//! validates, or an error naming the file.
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use visor_core::Rig;
use visor_core::dataset::{FeatureLoss, RecombineConfig, import};
use visor_core::env::EnvConfig;

static RIG: OnceLock<Rig> = OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let rig = RIG.get_or_init(|| Rig::preset("puma560").unwrap());
    let path = visor_fuzz::as_file(data, "csv");
    let loss = if data.len() % 2 == 0 {
        FeatureLoss::Discard
    } else {
        FeatureLoss::Split
    };
    match import(&path, rig, &EnvConfig::default(), &RecombineConfig::exact(), loss) {
        Ok((ds, _)) => ds.validate().unwrap(),
        Err(e) => visor_fuzz::names_file(&e, &path),
    }
});
