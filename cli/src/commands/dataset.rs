//! `visor dataset`.

use anyhow::Context;
use visor_core::Rig;
use visor_core::dataset::{
    self, CollectConfig, FeatureLoss, Format, ImportReport, RecombineConfig, Summary,
};
use visor_core::env::EnvConfig;

use crate::args::{
    DatasetArgs, DatasetCommand, FeatureLossArg, FormatArg, ImportArgs, RecombineArg,
};
use crate::progress::bar;

fn recombine_config(
    recipe: RecombineArg,
    offsets: Option<usize>,
    exact_window: Option<usize>,
) -> anyhow::Result<RecombineConfig> {
    let mut recombine = match recipe {
        RecombineArg::Exact => RecombineConfig::exact(),
        RecombineArg::Literal => RecombineConfig::literal(),
    };
    if let Some(j) = exact_window {
        if recipe == RecombineArg::Literal {
            anyhow::bail!("--exact-window needs --recombine exact");
        }
        recombine.exact_window = j;
    }
    if let Some(k) = offsets {
        recombine.offsets = k;
    }
    Ok(recombine)
}

fn format(f: FormatArg) -> Format {
    match f {
        FormatArg::Visor => Format::Visor,
        FormatArg::Npz => Format::Npz,
    }
}

pub fn run(a: DatasetArgs) -> anyhow::Result<()> {
    if let Some(DatasetCommand::Import(i)) = a.command {
        return import(i);
    }
    let Some(out) = a.out.clone() else {
        anyhow::bail!("--out is required: the dataset file to write");
    };
    let rig = Rig::resolve(&a.arm).context("--arm")?;
    let mut collect = CollectConfig {
        noise: a.noise,
        ..CollectConfig::default()
    };
    if let Some(e) = a.episodes {
        collect.episodes = e;
    }
    if let Some(s) = a.steps {
        collect.steps = s;
    }
    if let Some(s) = a.seed {
        collect.seed = s;
    }
    let recombine = recombine_config(a.recombine, a.offsets, a.exact_window)?;
    let env = EnvConfig::default();
    let pb = bar(collect.episodes as u64, "episodes");
    let ds = dataset::build(&rig, &env, &collect, &recombine, |done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    if ds.transitions.is_empty() {
        anyhow::bail!(
            "all {} episodes lost the feature before their {} steps ended; nothing written to {} \
             (try more --episodes or fewer --steps, or check the rig's camera)",
            collect.episodes,
            collect.steps,
            out.display()
        );
    }
    dataset::save(&ds, &out, format(a.format))?;
    let s = ds.summary();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_summary(&s);
        println!("wrote {}", out.display());
    }
    Ok(())
}

fn import(a: ImportArgs) -> anyhow::Result<()> {
    let rig = Rig::resolve(&a.rig).context("--rig")?;
    let recombine = recombine_config(a.recombine, a.offsets, a.exact_window)?;
    let mut env = EnvConfig::default();
    if let Some(b) = a.action_bound {
        env.action_bound = b;
        env.validate().context("--action-bound")?;
    }
    let loss = match a.feature_loss {
        FeatureLossArg::Discard => FeatureLoss::Discard,
        FeatureLossArg::Split => FeatureLoss::Split,
    };
    let (ds, report) = dataset::import(&a.file, &rig, &env, &recombine, loss)?;
    dataset::save(&ds, &a.out, format(a.format))?;
    let s = ds.summary();
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "summary": s, "import": report }))?
        );
    } else {
        print_import(&report);
        print_summary(&s);
        println!("wrote {}", a.out.display());
    }
    Ok(())
}

fn print_import(r: &ImportReport) {
    println!(
        "imported           {} ({} rows, {} episodes)",
        r.file, r.rows, r.episodes_in_file
    );
    println!(
        "kept               {} rows in {} episodes{}",
        r.rows_kept,
        r.episodes_kept,
        if r.feature_loss == FeatureLoss::Split {
            " (visible runs)"
        } else {
            ""
        }
    );
    println!(
        "dropped            {} rows lost the feature; {} episodes discarded for it ({} rows)",
        r.feature_lost_rows, r.episodes_discarded, r.rows_discarded
    );
    println!(
        "                   {} steps over the action bound (episode cut there); {} single-row runs",
        r.steps_over_bound, r.single_rows
    );
}

pub fn print_summary(s: &Summary) {
    println!("arm                {}", s.arm);
    println!(
        "episodes           {} kept, {} discarded (feature lost)",
        s.episodes_kept, s.episodes_discarded
    );
    println!("recorded steps     {} (kept episodes)", s.raw_steps);
    println!(
        "transitions        {} (offsets k = 1..={}{}{})",
        s.transitions,
        s.max_offset,
        if s.exact_window > 1 {
            format!(", exact pairs within {} steps", s.exact_window)
        } else {
            String::new()
        },
        if s.hold { ", hold" } else { "" }
    );
    println!("state / action dim {} / {}", s.state_dim, s.action_dim);
    let names = ["u (px)", "v (px)", "depth (mm)"];
    for (n, r) in names.iter().zip(&s.feature_range) {
        println!("{n:<18} {:.1} .. {:.1}", r[0], r[1]);
    }
    for (j, r) in s.joint_range.iter().enumerate() {
        println!("q{:<17} {:.3} .. {:.3} rad", j + 1, r[0], r[1]);
    }
    println!("max |action|       {:.4} rad", s.max_abs_action);
    println!(
        "reward             min {}, mean {}, max {}",
        sig(s.reward_min.into()),
        sig(s.reward_mean.into()),
        sig(s.reward_max.into())
    );
}

/// Four significant digits whatever the scale: eq. 14's rewards are often of order 1e-4, which
/// fixed decimals print as -0.000.
fn sig(x: f64) -> String {
    if x == 0.0 {
        // Hold transitions' −α·0 − β·0 is −0.
        "0".into()
    } else if (1e-2..1e5).contains(&x.abs()) {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}
