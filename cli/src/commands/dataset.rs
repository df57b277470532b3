//! `visor dataset`.

use anyhow::Context;
use visor_core::Rig;
use visor_core::dataset::{self, CollectConfig, Format, RecombineConfig, Summary};
use visor_core::env::EnvConfig;

use crate::args::{DatasetArgs, FormatArg, RecombineArg};
use crate::progress::bar;

pub fn run(a: DatasetArgs) -> anyhow::Result<()> {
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
    let mut recombine = match a.recombine {
        RecombineArg::Exact => RecombineConfig::exact(),
        RecombineArg::Literal => RecombineConfig::literal(),
    };
    if let Some(j) = a.exact_window {
        if a.recombine == RecombineArg::Literal {
            anyhow::bail!("--exact-window needs --recombine exact");
        }
        recombine.exact_window = j;
    }
    if let Some(k) = a.offsets {
        recombine.offsets = k;
    }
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
            a.out.display()
        );
    }
    let format = match a.format {
        FormatArg::Visor => Format::Visor,
        FormatArg::Npz => Format::Npz,
    };
    dataset::save(&ds, &a.out, format)?;
    let s = ds.summary();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_summary(&s);
        println!("wrote {}", a.out.display());
    }
    Ok(())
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
        "reward             min {:.3}, mean {:.3}, max {:.3}",
        s.reward_min, s.reward_mean, s.reward_max
    );
}
