//! Controllers, metrics and experiments.

// The helpers below fail a test the way its assertions do: by panicking.
#![allow(clippy::unwrap_used)]

use visor_core::Rig;
use visor_core::control::{Controller, Ibvs, IbvsConfig, Mfac, MfacConfig, MfacLaw, Zero};
use visor_core::env::EnvConfig;
use visor_core::eval::{
    ControllerGroup, Episode, Experiment, estimate, evaluate, experiments, run_episode,
    run_metrics, t975,
};

fn static_episode(rig: &Rig, steps: usize) -> Episode {
    let start_q = rig
        .joints_for_point(&rig.workspace.to_world(&nalgebra::Vector3::zeros()), 1e-5)
        .unwrap();
    let goal_q: Vec<f64> = start_q
        .iter()
        .enumerate()
        .map(|(j, q)| q + if j % 2 == 0 { 0.06 } else { -0.05 })
        .collect();
    let goal = rig.observe(&goal_q);
    assert!(goal.visible());
    Episode {
        label: "static".into(),
        start_q,
        targets: vec![goal.features; steps],
        target_points: vec![rig.arm.tool_point(&goal_q); steps],
    }
}

/// A file of the repository, by its path from the root.
fn repo_path(rel: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel)
}

/// A file under `examples/`, as `--arm` takes it.
fn example(rel: &str) -> String {
    repo_path(&format!("examples/{rel}")).display().to_string()
}

/// The bundled (browser) MN-MD3+BC policy of a preset rig.
fn bundled_policy(arm: &str) -> visor_core::algo::Policy {
    visor_core::algo::load_policy(&repo_path(&format!(
        "web/policies/{arm}_mnmd3bc.safetensors"
    )))
    .unwrap()
}

fn final_error(rig: &Rig, c: &mut dyn Controller, ep: &Episode) -> f64 {
    let tr = run_episode(rig, &EnvConfig::default(), c, ep, 0).unwrap();
    let m = run_metrics(&tr.features, &tr.targets, &tr.lost, 5.0);
    assert_eq!(m.feature_losses, 0);
    let f = tr.features.last().unwrap();
    let t = tr.targets.last().unwrap();
    ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2) + (f[2] - t[2]).powi(2)).sqrt()
}

#[test]
fn mfac_converges_on_a_static_target() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let ep = static_episode(&rig, 600);
        let start = {
            let f = rig.observe(&ep.start_q).features;
            let t = ep.targets[0];
            ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2) + (f[2] - t[2]).powi(2)).sqrt()
        };
        let mut mfac = Mfac::new(MfacConfig::default(), rig.arm.n());
        let e = final_error(&rig, &mut mfac, &ep);
        assert!(
            start > 20.0 && e < 2.0,
            "{arm}: MFAC from {start:.1} to {e:.2}"
        );
    }
}

/// The exact minimiser of MFAC's criterion corrects every direction of the error at the rate ρ,
/// so with ρ = 1 it reaches a static target in a few steps after probing, where the compact
/// form's weak directions (gain ρ σᵢ² / (λ + Σ σ²)) still lag with its best ρ.
#[test]
fn mfac_exact_law_converges_in_a_few_steps() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let n = rig.arm.n();
        // Probing takes 2n steps; then ten steps of control.
        let ep = static_episode(&rig, 2 * n + 10);
        let cfg = |law, rho| MfacConfig {
            law,
            rho,
            lambda: 0.1,
            mu: 0.01,
            feature_scale: 100.0,
            ..MfacConfig::default()
        };
        let exact = final_error(&rig, &mut Mfac::new(cfg(MfacLaw::Exact, 1.0), n), &ep);
        let compact = (1..=6)
            .map(|r| {
                final_error(
                    &rig,
                    &mut Mfac::new(cfg(MfacLaw::Compact, r as f64), n),
                    &ep,
                )
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            exact < 1.0 && exact < 0.5 * compact,
            "{arm}: exact law {exact:.2}, best compact {compact:.2}"
        );
    }
}

#[test]
fn ibvs_converges_fast_and_zero_does_not_move() {
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let ep = static_episode(&rig, 30);
        let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
        assert!(final_error(&rig, &mut ibvs, &ep) < 0.5, "{arm}");
        let tr = run_episode(&rig, &EnvConfig::default(), &mut Zero, &ep, 0).unwrap();
        let f0 = rig.observe(&ep.start_q).features;
        assert!(tr.features.iter().all(|f| f == &f0));
    }
}

#[test]
fn metrics_on_hand_made_series() {
    let t = vec![[0.0, 0.0, 0.0]; 5];
    let f = vec![
        [3.0, 4.0, 0.0],
        [0.0, 0.0, 6.0],
        [1.0, 0.0, 0.0],
        [0.0, 2.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let m = run_metrics(&f, &t, &[false, true, false, false, false], 2.5);
    // Errors 5, 6, 1, 2, 1.
    assert!((m.mean_error - 3.0).abs() < 1e-12);
    assert!((m.error_variance - (4.0 + 9.0 + 4.0 + 1.0 + 4.0) / 5.0).abs() < 1e-12);
    assert_eq!(m.convergence_steps, 3, "below 2.5 from step 3 on");
    assert!((m.component_error[0] - 4.0 / 5.0).abs() < 1e-12);
    assert!((m.component_error[2] - 7.0 / 5.0).abs() < 1e-12);
    assert!((m.final_mae - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(m.feature_losses, 1);
    let never = run_metrics(&f, &t, &[false; 5], 0.5);
    assert_eq!(never.convergence_steps, 6);
    let e = estimate(&[2.0, 4.0, 6.0, 8.0]);
    assert!((e.mean - 5.0).abs() < 1e-12);
    assert!((e.ci95 - t975(3) * (20.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
    assert_eq!(estimate(&[7.0]).ci95, 0.0);
}

#[test]
fn every_experiment_builds_with_reachable_visible_targets() {
    for (arm, exps) in [
        (
            "puma560",
            vec!["spiral", "circle", "static", "static-random"],
        ),
        (
            "wpr1",
            vec![
                "spiral",
                "circle",
                "static",
                "static-random",
                "tracking-linear",
                "tracking-complex",
            ],
        ),
    ] {
        let rig = Rig::preset(arm).unwrap();
        for name in exps {
            let exp = Experiment::parse(name).unwrap();
            let eps = experiments::episodes(&rig, &exp, 0)
                .unwrap_or_else(|e| panic!("{arm} {name}: {e}"));
            for ep in &eps {
                rig.arm.check(&ep.start_q).unwrap();
                assert!(
                    rig.observe(&ep.start_q).visible(),
                    "{arm} {name}: start not visible"
                );
                for (t, p) in ep.targets.iter().zip(&ep.target_points) {
                    assert!(
                        rig.camera.project(p).visible()
                            && rig.camera.classify(t) == visor_core::camera::Visibility::Visible
                    );
                    assert!(
                        rig.joints_for_point(p, 1e-3).is_some(),
                        "{arm} {name}: {p} unreachable"
                    );
                }
            }
        }
    }
    let rig = Rig::preset("wpr1").unwrap();
    let eps = experiments::episodes(&rig, &Experiment::Static, 0).unwrap();
    assert_eq!(eps.len(), 10);
    assert_eq!(eps[1].targets[0], [530.0, 213.0, 818.0]);
    assert_eq!(eps[0].targets.len(), 50);
}

/// `static-random` starts where its targets are: calibrated IBVS reaches every one of them on
/// both presets and the KUKA example, on the reported seed and on two others. Regression: the
/// puma560's runs started at its home pose, 0.46 m above the workspace, and IBVS stalled at a
/// joint limit on most targets (mean error 182, final MAE 52 on seed 0). A home pose that
/// already puts the tool among the targets (the KUKA example's) stays the start.
#[test]
fn static_random_starts_where_calibrated_ibvs_reaches_every_target() {
    let iiwa = example("kuka_iiwa/rig.toml");
    for arm in ["puma560", "wpr1", iiwa.as_str()] {
        let rig = Rig::resolve(arm).unwrap();
        let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
        for seed in [0, 7, 5151] {
            let eps = experiments::episodes(&rig, &Experiment::StaticRandom, seed).unwrap();
            assert_eq!(eps.len(), 30);
            for ep in &eps {
                let e = final_error(&rig, &mut ibvs, ep);
                assert!(
                    e < 0.5,
                    "{arm} seed {seed} {}: IBVS ends {e:.1} off",
                    ep.label
                );
            }
        }
        if arm == iiwa {
            let eps = experiments::episodes(&rig, &Experiment::StaticRandom, 0).unwrap();
            assert_eq!(eps[0].start_q, rig.arm.home_controlled());
        }
    }
}

/// A bare URDF's auto view centres the workspace on the home tool point; the iiwa's zero pose
/// stands straight up at full reach, so the tuned MFAC's lissajous path leaves the reach. The
/// error names the controller, the arm, the point and what to change, instead of a bare
/// "lissajous did not converge" under `--controllers`.
#[test]
fn mfac_tuning_that_does_not_fit_the_rig_says_what_to_change() {
    let urdf = example("kuka_iiwa/model.urdf");
    let rig = Rig::resolve(&urdf).unwrap();
    let names = ["ibvs".to_string(), "mfac-tuned".to_string()];
    let Err(e) = visor_core::eval::controller_groups(&names, &[], &rig) else {
        panic!("mfac-tuned built on a workspace at the edge of reach");
    };
    let e = e.to_string();
    for part in [
        "mfac-tuned",
        "lbr_iiwa",
        "lissajous",
        "not reachable",
        "[workspace]",
    ] {
        assert!(e.contains(part), "{e}");
    }
    assert!(visor_core::eval::controller_groups(&names[..1], &[], &rig).is_ok());
}

#[test]
fn bad_experiments_and_csv_files_are_explained() {
    assert!(
        Experiment::parse("helix")
            .unwrap_err()
            .to_string()
            .contains("unknown experiment `helix`")
    );
    let rig = Rig::preset("puma560").unwrap();
    let dir = std::env::temp_dir().join(format!("visor-csv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let case = |name: &str, text: &str, needle: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let err = experiments::episodes(
            &rig,
            &Experiment::parse(&format!("csv:{}", p.display())).unwrap(),
            0,
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
    };
    case(
        "cols.csv",
        "time,x,y,z\n0,0.5,-0.1,0\n1,0.5,-0.1\n",
        "expected 4 columns",
    );
    case("nan.csv", "0,0.5,-0.1,0\n1,abc,-0.1,0\n", "non-numeric");
    case(
        "time.csv",
        "0,0.5,-0.1,0\n0,0.5,-0.1,0.01\n",
        "does not increase",
    );
    case("far.csv", "0,0.5,-0.1,0\n1,3.0,0,0\n", "target 1");
    case("short.csv", "0,0.5,-0.1,0\n", "at least 2 rows");
    let ok = dir.join("ok.csv");
    std::fs::write(
        &ok,
        "time,x,y,z\n0,0.5,-0.1,0\n0.05,0.505,-0.1,0\n0.1,0.51,-0.1,0\n",
    )
    .unwrap();
    let eps = experiments::episodes(
        &rig,
        &Experiment::parse(&format!("csv:{}", ok.display())).unwrap(),
        0,
    )
    .unwrap();
    assert_eq!(eps[0].targets.len(), 3);
}

/// A tracking run does not start pressed against a joint limit when the start point can be
/// reached with room: a 0.1 m circle through (0.6, −0.1, −0.025) m on the puma560 used to start
/// at q2 = −44.1° (limit −45°), and the calibrated IBVS stayed 112 px off the whole path.
#[test]
fn a_csv_path_starts_clear_of_the_joint_limits_and_is_tracked() {
    let rig = Rig::preset("puma560").unwrap();
    let dir = std::env::temp_dir().join(format!("visor-csv-start-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("circle.csv");
    let rows: String = (0..200)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 200.0;
            format!(
                "{},{},{},-0.025\n",
                0.05 * i as f64,
                0.5 + 0.1 * a.cos(),
                -0.1 + 0.1 * a.sin()
            )
        })
        .collect();
    std::fs::write(&p, format!("time,x,y,z\n{rows}")).unwrap();
    let eps = experiments::episodes(
        &rig,
        &Experiment::parse(&format!("csv:{}", p.display())).unwrap(),
        0,
    )
    .unwrap();
    let margin = rig.limit_margin(&eps[0].start_q).to_degrees();
    assert!(margin >= 3.0, "start {margin:.2}° from a limit");
    let mut ibvs = Ibvs::new(rig.clone(), IbvsConfig::default());
    let tr = run_episode(&rig, &EnvConfig::default(), &mut ibvs, &eps[0], 0).unwrap();
    let m = run_metrics(&tr.features, &tr.targets, &tr.lost, 10.0);
    assert!(m.mean_error < 5.0, "IBVS mean error {:.1} px", m.mean_error);
}

#[test]
fn evaluation_aggregates_over_runs() {
    let rig = Rig::preset("wpr1").unwrap();
    let mut groups = vec![
        ControllerGroup {
            label: "zero".into(),
            instances: vec![Box::new(Zero)],
        },
        ControllerGroup {
            label: "IBVS".into(),
            instances: vec![Box::new(Ibvs::new(rig.clone(), IbvsConfig::default()))],
        },
    ];
    let r = evaluate(&rig, &Experiment::TrackingLinear, &mut groups, 3, 0).unwrap();
    assert!(r.noise);
    assert_eq!(r.controllers[0].runs, 3);
    assert!(r.controllers[1].mean_error.mean < 0.1 * r.controllers[0].mean_error.mean);
    assert!(
        r.controllers[1].mean_error.ci95 > 0.0,
        "noise seeds give a spread"
    );
}

/// A policy trained (briefly) on the literal dataset must beat standing still.
#[test]
fn a_trained_policy_beats_the_zero_controller() {
    use visor_core::algo::{TrainConfig, Trainer};
    use visor_core::control::PolicyController;
    use visor_core::dataset::{self, CollectConfig, RecombineConfig};
    use visor_core::tensor::Cpu;
    let rig = Rig::preset("puma560").unwrap();
    let collect = CollectConfig::walks(8, 1000);
    let ds = dataset::build(
        &rig,
        &EnvConfig::default(),
        &collect,
        &RecombineConfig {
            offsets: 1,
            ..RecombineConfig::literal()
        },
        |_, _| {},
    )
    .unwrap();
    let mut be = Cpu::new();
    let cfg = TrainConfig {
        steps: 6000,
        batch: 32,
        ..TrainConfig::default()
    };
    let mut tr = Trainer::new(&mut be, cfg, 1, &ds.transitions, 0.05).unwrap();
    for _ in 0..6000 {
        tr.step(&mut be);
    }
    let pol = tr.policy(&mut be, 0, &rig.spec());
    let mut groups = vec![
        ControllerGroup {
            label: "zero".into(),
            instances: vec![Box::new(Zero)],
        },
        ControllerGroup {
            label: "policy".into(),
            instances: vec![Box::new(PolicyController::new(pol))],
        },
    ];
    let r = evaluate(&rig, &Experiment::Static, &mut groups, 1, 0).unwrap();
    let (zero, learned) = (
        r.controllers[0].mean_error.mean,
        r.controllers[1].mean_error.mean,
    );
    assert!(
        learned < 0.7 * zero,
        "static: policy {learned:.1} vs zero {zero:.1}"
    );
}

/// A hand-made puma560 policy with one hidden unit, `relu(w1 · x + b1)`, and the action
/// `0.05 · tanh(w2 · h + b2)`: its action is known in closed form.
fn one_unit_policy(
    rig: &Rig,
    w1: Vec<f32>,
    b1: f32,
    w2: [f32; 3],
    b2: [f32; 3],
    input: visor_core::algo::InputMap,
) -> visor_core::algo::Policy {
    use visor_core::algo::{DenseLayer, Normalizer, Policy, TrainConfig};
    let p = Policy {
        layers: vec![
            DenseLayer {
                inp: 9,
                out: 1,
                weight: w1,
                bias: vec![b1],
            },
            DenseLayer {
                inp: 1,
                out: 3,
                weight: w2.to_vec(),
                bias: b2.to_vec(),
            },
        ],
        input,
        norm: Normalizer::identity(9),
        action_bound: 0.05,
        rig: rig.spec(),
        config: TrainConfig {
            hidden: vec![1],
            ..TrainConfig::default()
        },
        step: 0,
    };
    p.validate().unwrap();
    p
}

/// The first layer of a [`one_unit_policy`] whose hidden unit reads the u error handed to the
/// network (`relu(e_u)`, the error input clipped at `clip`): the probe of the moving-target aids.
fn u_error_unit(clip: f32) -> (Vec<f32>, visor_core::algo::InputMap) {
    use visor_core::algo::{InputMap, StateEncoding};
    let mut w1 = vec![0.0; 9];
    w1[3] = 1.0;
    let input = InputMap {
        encoding: StateEncoding::Error,
        error_clip: clip,
    };
    (w1, input)
}

/// A policy that always pushes joint 1 the same way walks off any static target; the step guard
/// returns the arm to the best pose it reached, so the error ends where it was best (plus the
/// tolerance) instead of growing. Moving targets are left to the policy.
#[test]
fn the_step_guard_keeps_a_bad_policy_from_walking_off_a_static_target() {
    use visor_core::algo::InputMap;
    use visor_core::control::{GuardConfig, PolicyController};
    let rig = Rig::preset("puma560").unwrap();
    let constant = one_unit_policy(
        &rig,
        vec![0.0; 9],
        0.0,
        [0.0; 3],
        [0.5, 0.0, 0.0],
        InputMap::RAW,
    );
    let ep = static_episode(&rig, 40);
    let start = rig.observe(&ep.start_q).features;
    let goal = ep.targets[0];
    let d = |a: &[f64; 3]| {
        ((a[0] - goal[0]).powi(2) + (a[1] - goal[1]).powi(2) + (a[2] - goal[2]).powi(2)).sqrt()
    };
    let run = |c: &mut PolicyController| {
        let tr = run_episode(&rig, &EnvConfig::default(), c, &ep, 0).unwrap();
        let errs: Vec<f64> = tr.features.iter().map(d).collect();
        (
            errs.iter().copied().fold(d(&start), f64::min),
            *errs.last().unwrap(),
        )
    };
    let mut free = PolicyController::new(constant.clone()).with_guard(GuardConfig {
        enabled: false,
        ..GuardConfig::default()
    });
    let (_, end_free) = run(&mut free);
    assert!(
        end_free > 2.0 * d(&start),
        "the unguarded policy walks away: {end_free}"
    );
    let mut guarded = PolicyController::new(constant);
    let (best, end) = run(&mut guarded);
    let g = GuardConfig::default();
    assert!(
        end <= best + g.abs + g.rel * best + 1e-9,
        "guarded: ends at {end}, best {best}"
    );
    assert!(end <= d(&start) + g.abs + g.rel * d(&start));
}

/// The static-target aids (extrapolation of clipped steps, integral action near the target) on
/// the bundled wpr1 policy and Table 5's targets: the final error shrinks, the run's mean error
/// does not grow, and with the aids off the controller is the bare policy plus the guard.
#[test]
fn static_aids_remove_the_last_pixels_on_table5() {
    use visor_core::control::{GuardConfig, PolicyController};
    use visor_core::eval::Experiment;
    use visor_core::eval::experiments::episodes;
    let p = bundled_policy("wpr1");
    let rig = Rig::from_spec(p.rig.clone()).unwrap();
    let eps = episodes(&rig, &Experiment::Static, 0).unwrap();
    let score = |c: &mut PolicyController| {
        let (mut mae, mut mean) = (0.0, 0.0);
        for ep in &eps {
            let tr = run_episode(&rig, &EnvConfig::default(), c, ep, 0).unwrap();
            let (f, t) = (tr.features.last().unwrap(), tr.targets.last().unwrap());
            mae += (0..3).map(|k| (f[k] - t[k]).abs()).sum::<f64>() / 3.0;
            mean += tr
                .features
                .iter()
                .zip(&tr.targets)
                .map(|(f, t)| visor_core::camera::feature_distance(f, t))
                .sum::<f64>()
                / tr.features.len() as f64;
        }
        (mae / eps.len() as f64, mean / eps.len() as f64)
    };
    let (mae_off, mean_off) = score(&mut PolicyController::new(p.clone()).with_guard(
        GuardConfig {
            extrapolate: false,
            integral_gain: 0.0,
            ..GuardConfig::default()
        },
    ));
    let (mae_on, mean_on) = score(&mut PolicyController::new(p));
    // (One of the ten targets stalls about 20 px short for this policy either way; the others
    // end within a pixel only with the aids.)
    assert!(
        mae_on < 0.7 * mae_off,
        "MAE at the end: {mae_on} with the aids, {mae_off} without"
    );
    assert!(
        mean_on <= mean_off,
        "mean error: {mean_on} with the aids, {mean_off} without"
    );
}

/// The tuned MFAC (chosen on the lissajous path and targets of its own) is a fair baseline: on
/// the puma560's spiral, a path it was not tuned on, it reaches the paper's MFAC (10.44 px).
#[test]
fn tuned_mfac_reaches_the_papers_mfac_on_the_spiral() {
    let rig = Rig::preset("puma560").unwrap();
    let tuning = visor_core::eval::tune_mfac_cached(&rig).unwrap();
    assert_eq!(tuning.best.law, MfacLaw::Exact, "{:?}", tuning.best);
    let ctrl = Mfac::labelled(tuning.best.clone(), rig.arm.n(), "MFAC (tuned)");
    let r =
        visor_core::eval::evaluate_one(&rig, &Experiment::Spiral, Box::new(ctrl), 1, 0).unwrap();
    assert!(
        r.mean_error.mean < 10.44,
        "tuned MFAC on the spiral: {:.2}",
        r.mean_error.mean
    );
}

/// Probing without the return takes n steps, one per joint, and still gives each joint's column
/// of the feature Jacobian (to first order in the probe); with the return it takes 2n.
#[test]
fn mfac_probing_estimates_the_jacobian_either_way() {
    use visor_core::env::ServoEnv;
    for arm in ["puma560", "wpr1"] {
        let rig = Rig::preset(arm).unwrap();
        let n = rig.arm.n();
        let ep = static_episode(&rig, 1);
        let truth = Ibvs::new(rig.clone(), IbvsConfig::default()).feature_jacobian(&ep.start_q);
        for probe_return in [true, false] {
            let cfg = MfacConfig {
                probe_return,
                probe: 1e-4,
                // No adaptation: Φ stays what probing measured.
                eta: 0.0,
                ..MfacConfig::default()
            };
            let mut mfac = Mfac::new(cfg, n);
            let mut env = ServoEnv::new(rig.clone(), EnvConfig::default(), 0).unwrap();
            env.reset(&ep.start_q).unwrap();
            env.set_target(ep.targets[0]);
            let mut dq = vec![0.0; n];
            let steps = if probe_return { 2 * n } else { n };
            for _ in 0..steps {
                mfac.act(&env.state(), &mut dq);
                assert_eq!(
                    dq.iter().filter(|v| **v != 0.0).count(),
                    1,
                    "one joint a step"
                );
                env.step(&dq).unwrap();
            }
            // The next call ends probing and controls.
            mfac.act(&env.state(), &mut dq);
            assert!(dq.iter().filter(|v| **v != 0.0).count() > 1);
            let err = (mfac.phi() - &truth).norm() / truth.norm();
            assert!(
                err < 1e-2,
                "{arm}, return {probe_return}: relative error {err:.2e}"
            );
        }
    }
}

/// The policy on `ep` with `guard`, mean feature error averaged over `seeds` noise draws (one
/// run when noise is off).
fn episode_error(
    p: &visor_core::algo::Policy,
    guard: &visor_core::control::GuardConfig,
    ep: &Episode,
    noise: bool,
    seeds: u64,
) -> f64 {
    use visor_core::control::PolicyController;
    let rig = Rig::from_spec(p.rig.clone()).unwrap();
    let env = EnvConfig {
        noise,
        ..EnvConfig::default()
    };
    let runs = if noise { seeds } else { 1 };
    let mut c = PolicyController::new(p.clone()).with_guard(guard.clone());
    (0..runs)
        .map(|seed| {
            let tr = run_episode(&rig, &env, &mut c, ep, 3 + seed).unwrap();
            run_metrics(&tr.features, &tr.targets, &tr.lost, 10.0).mean_error
        })
        .sum::<f64>()
        / runs as f64
}

/// [`episode_error`] on the policy's rig's lissajous tuning path.
fn lissajous_error(
    p: &visor_core::algo::Policy,
    guard: &visor_core::control::GuardConfig,
    noise: bool,
    seeds: u64,
) -> f64 {
    use visor_core::eval::Experiment;
    use visor_core::eval::experiments::episodes;
    let rig = Rig::from_spec(p.rig.clone()).unwrap();
    let ep = &episodes(&rig, &Experiment::Lissajous, 0).unwrap()[0];
    episode_error(p, guard, ep, noise, seeds)
}

/// A `bench/study/` tuning path at twice its speed (every second target).
fn twice_as_fast(rig: &Rig, file: &str) -> Episode {
    let mut ep =
        visor_core::eval::experiments::csv_episode(rig, &repo_path(&format!("bench/study/{file}")))
            .unwrap();
    ep.targets = ep.targets.iter().step_by(2).copied().collect();
    ep.target_points = ep.target_points.iter().step_by(2).copied().collect();
    ep
}

/// [`lissajous_error`] with the default guard and with `without`: ((clean, clean without),
/// (noisy, noisy without)), the noisy ones over 4 noise draws.
fn default_against(
    p: &visor_core::algo::Policy,
    without: visor_core::control::GuardConfig,
) -> ((f64, f64), (f64, f64)) {
    let with = visor_core::control::GuardConfig::default();
    (
        (
            lissajous_error(p, &with, false, 1),
            lissajous_error(p, &without, false, 1),
        ),
        (
            lissajous_error(p, &with, true, 4),
            lissajous_error(p, &without, true, 4),
        ),
    )
}

/// Integral action on moving targets: on the tuning paths of both rigs (noise off), the bundled
/// policies track with a smaller mean error with it than without, and with camera noise on it
/// does not make tracking worse.
#[test]
fn moving_integral_action_removes_the_tracking_bias() {
    use visor_core::control::GuardConfig;
    for arm in ["puma560", "wpr1"] {
        let without = GuardConfig {
            moving_integral_gain: 0.0,
            ..GuardConfig::default()
        };
        let ((on, off), (noisy_on, noisy_off)) = default_against(&bundled_policy(arm), without);
        assert!(on < 0.7 * off, "{arm}: {on:.3} with, {off:.3} without");
        assert!(
            noisy_on < noisy_off,
            "{arm}, noise: {noisy_on:.3} with, {noisy_off:.3} without"
        );
    }
}

/// The shift the moving-target integral adds to the u error handed to `probe`, a policy whose
/// joint-1 action is `0.05 · tanh(0.01 · e_u)` (see [`u_error_unit`]), step by step: the target
/// moves 1 px a step in u and the arm lands `short(k)` px short of the target it was given.
fn integral_shifts(
    probe: &visor_core::algo::Policy,
    guard: visor_core::control::GuardConfig,
    steps: usize,
    short: impl Fn(usize) -> f64,
) -> Vec<f64> {
    use visor_core::control::{Controller, PolicyController};
    let mut c = PolicyController::new(probe.clone()).with_guard(guard);
    c.reset();
    let mut dq = [0.0; 3];
    let mut out = Vec::new();
    for k in 0..steps {
        let target = 500.0 + k as f64;
        let f = target - 1.0 - short(k);
        c.act(
            &[f, 300.0, 1000.0, target, 300.0, 1000.0, 0.0, 0.0, 0.0],
            &mut dq,
        );
        let handed = 100.0 * (dq[0] / 0.05).atanh();
        out.push(handed - (target - f));
    }
    out
}

/// A moving-target integral that has pushed the residual beyond `moving_integral_radius` is not
/// left frozen there: it decays by `moving_integral_leak` a step (with the leak at 1 it would
/// hold its shift for good). Read through a policy whose first action is a monotone function of
/// the error it is handed, so the integral's shift shows in the action.
#[test]
fn moving_integral_leaks_away_beyond_the_radius() {
    use visor_core::control::GuardConfig;
    let rig = Rig::preset("puma560").unwrap();
    // action 0 = 0.05 · tanh(0.01 · e_u): e_u is the u error handed to the network.
    let (w1, input) = u_error_unit(30.0);
    let probe = one_unit_policy(&rig, w1, 100.0, [0.01, 0.0, 0.0], [-1.0, 0.0, 0.0], input);
    // For 20 steps the arm lands 2 px short of each target (within the radius: summed), then
    // 12 px short for 30 (beyond it: nothing summed).
    let short = |k: usize| if k < 20 { 2.0 } else { 12.0 };
    let g = GuardConfig::default();
    assert!(2.0 < g.moving_integral_radius && g.moving_integral_radius < 12.0);
    let leaky = integral_shifts(&probe, g.clone(), 50, short);
    let frozen = integral_shifts(
        &probe,
        GuardConfig {
            moving_integral_leak: 1.0,
            ..g.clone()
        },
        50,
        short,
    );
    // 19 summed steps of 2 px: a shift of 0.4 · 38 = 15.2 px (no jitter, so no noise weight).
    let full = g.moving_integral_gain * 38.0;
    assert!((frozen[20] - full).abs() < 0.05, "{}", frozen[20]);
    assert!((frozen[49] - full).abs() < 0.05, "{}", frozen[49]);
    assert!(
        (leaky[20] - full * g.moving_integral_leak).abs() < 0.05,
        "{}",
        leaky[20]
    );
    let left = full * g.moving_integral_leak.powi(30);
    assert!(
        (leaky[49] - left).abs() < 0.05 && left < 1.0,
        "after 30 steps beyond the radius: {} (expected {left})",
        leaky[49]
    );
}

/// Conditional integration: after a step that used at least `moving_integral_saturation` of the
/// action bound the moving-target integral sums nothing. The probe's second joint moves a
/// constant `0.05 · tanh(b)`: at `b = 2` (0.048 rad, 96% of the bound) every step is saturated
/// and the shift stays 0; at `b = 0.5` (46%) the same residuals are summed.
#[test]
fn a_saturated_step_adds_nothing_to_the_moving_integral() {
    use visor_core::control::GuardConfig;
    let rig = Rig::preset("puma560").unwrap();
    let g = GuardConfig::default();
    assert_eq!(g.moving_integral_saturation, 0.95);
    let shifts = |b: f32, guard: GuardConfig| {
        let (w1, input) = u_error_unit(30.0);
        let probe = one_unit_policy(&rig, w1, 100.0, [0.01, 0.0, 0.0], [-1.0, b, 0.0], input);
        integral_shifts(&probe, guard, 20, |_| 2.0)
    };
    let full = g.moving_integral_gain * 38.0;
    let free = shifts(0.5, g.clone());
    assert!((free[19] - full).abs() < 0.05, "{}", free[19]);
    let saturated = shifts(2.0, g.clone());
    assert!(saturated.iter().all(|v| v.abs() < 1e-4), "{saturated:?}");
    let always = GuardConfig {
        moving_integral_saturation: 2.0,
        ..g
    };
    let summed = shifts(2.0, always);
    assert!((summed[19] - full).abs() < 0.05, "{}", summed[19]);
}

/// Conditional integration on the tuning paths: at twice its speed the puma560's
/// figure-of-eight (`bench/study/`) leaves the bundled policy's arm behind far enough to
/// saturate, and summing regardless winds the integral up (measured 1.93 → 3.37 without noise,
/// 2.91 → 3.28 with it); on the lissajous tuning paths at their own speed, where the arm keeps
/// up, the two agree within 1% on both rigs.
#[test]
fn conditional_integration_keeps_a_fast_path_from_winding_up() {
    use visor_core::control::GuardConfig;
    let always = GuardConfig {
        moving_integral_saturation: 2.0,
        ..GuardConfig::default()
    };
    for arm in ["puma560", "wpr1"] {
        let p = bundled_policy(arm);
        let (on, off) = (
            lissajous_error(&p, &GuardConfig::default(), false, 1),
            lissajous_error(&p, &always, false, 1),
        );
        assert!(
            (on - off).abs() < 0.01 * off,
            "{arm}, lissajous: {on:.3} conditional, {off:.3} always"
        );
    }
    let p = bundled_policy("puma560");
    let rig = Rig::from_spec(p.rig.clone()).unwrap();
    let fast = twice_as_fast(&rig, "puma560_eight.csv");
    for (noise, gain) in [(false, 0.7), (true, 1.0)] {
        let (on, off) = (
            episode_error(&p, &GuardConfig::default(), &fast, noise, 4),
            episode_error(&p, &always, &fast, noise, 4),
        );
        assert!(
            on < gain * off,
            "noise {noise}: {on:.3} conditional, {off:.3} always"
        );
    }
}

/// Noise weighting of the moving residual: with camera noise on it lowers the tracking error of
/// the bundled policies on both rigs' tuning paths, and with noise off (no jitter to weigh) it
/// leaves the error within 2%.
#[test]
fn noise_weighting_lowers_noisy_tracking_and_leaves_clean_tracking() {
    use visor_core::control::GuardConfig;
    for arm in ["puma560", "wpr1"] {
        let without = GuardConfig {
            residual_noise_scale: 0.0,
            ..GuardConfig::default()
        };
        let ((on, off), (noisy_on, noisy_off)) = default_against(&bundled_policy(arm), without);
        assert!(
            noisy_on < 0.95 * noisy_off,
            "{arm}, noise: {noisy_on:.3} weighted, {noisy_off:.3} not"
        );
        assert!(
            (on - off).abs() < 0.02 * off,
            "{arm}, no noise: {on:.3} weighted, {off:.3} not"
        );
    }
}

/// A moving target far behind the arm (beyond `moving_query_radius`): at twice its speed (every
/// second target), the puma560's figure-of-eight tuning path (`bench/study/`) is tracked by the
/// bundled policy with at least 10% less error through the nearer query than with the direct
/// answer alone, and the wpr1's loop no worse; on the lissajous tuning path at its own speed,
/// where the arm keeps up, the two are within 1% on both rigs.
#[test]
fn a_far_moving_target_is_approached_through_a_nearer_query() {
    use visor_core::control::GuardConfig;
    for (arm, path, gain) in [
        ("puma560", "puma560_eight.csv", 0.9),
        ("wpr1", "wpr1_loop.csv", 1.0),
    ] {
        let p = bundled_policy(arm);
        let rig = Rig::from_spec(p.rig.clone()).unwrap();
        let (with, direct) = (
            GuardConfig::default(),
            GuardConfig {
                moving_query_radius: 0.0,
                ..GuardConfig::default()
            },
        );
        let (on, off) = (
            lissajous_error(&p, &with, false, 1),
            lissajous_error(&p, &direct, false, 1),
        );
        assert!(
            (on - off).abs() < 0.01 * off,
            "{arm}, lissajous: {on:.3} with the query, {off:.3} without"
        );
        let fast = twice_as_fast(&rig, path);
        let (on, off) = (
            episode_error(&p, &with, &fast, false, 1),
            episode_error(&p, &direct, &fast, false, 1),
        );
        assert!(
            on <= gain * off,
            "{arm}, {path} at twice its speed: {on:.3} with the query, {off:.3} without"
        );
    }
}

/// The nearer query's step is taken only where it agrees with the direct answer and where,
/// scaled up to the whole error, it stays within `moving_query_max_stretch` times the action
/// bound. Read through a policy whose action is `0.05 · tanh(w · e_u + b)` per joint: with
/// `b = 0` the two answers agree, and the step is the answer for the target at the radius,
/// scaled by `‖e‖ / radius`; with `b = −2` the answer at 15 px points the other way than at
/// 30 px, and the direct one is kept; 60 px behind, the scaled step would need four times the
/// bound, and the direct one is kept too.
#[test]
fn the_nearer_query_is_taken_only_where_it_agrees_and_reaches() {
    use visor_core::control::{Controller, GuardConfig, PolicyController};
    let rig = Rig::preset("puma560").unwrap();
    let (w1, input) = u_error_unit(100.0);
    // The target moves 1 px a step in u; at the second step it is `behind` px ahead of the arm.
    let second_step = |w: [f32; 3], b: [f32; 3], behind: f64, guard: GuardConfig| {
        let p = one_unit_policy(&rig, w1.clone(), 0.0, w, b, input);
        let mut c = PolicyController::new(p).with_guard(guard);
        let mut dq = [0.0; 3];
        for (k, target) in [499.0, 500.0].into_iter().enumerate() {
            let f = if k == 0 { target } else { target - behind };
            c.act(
                &[f, 300.0, 1000.0, target, 300.0, 1000.0, 0.0, 0.0, 0.0],
                &mut dq,
            );
        }
        dq
    };
    let g = GuardConfig::default();
    let r = g.moving_query_radius;
    assert_eq!((r, g.moving_query_max_stretch), (15.0, 2.0));
    let act = |w: f32, b: f32, e: f64| 0.05 * (w as f64 * e + b as f64).tanh();
    let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
    let direct = GuardConfig {
        moving_query_radius: 0.0,
        ..g.clone()
    };
    let one = |w: f32, b: f32| ([w, 0.0, 0.0], [b, 0.0, 0.0]);
    // Agreeing: the step for 15 px, doubled; without the query, the direct answer for 30 px.
    let (w, b) = one(0.01, 0.0);
    let agree = second_step(w, b, 30.0, g.clone())[0];
    assert!(close(agree, 2.0 * act(0.01, 0.0, r)), "{agree}");
    let plain = second_step(w, b, 30.0, direct)[0];
    assert!(close(plain, act(0.01, 0.0, 30.0)), "{plain}");
    // Disagreeing: the answer at 15 px is negative, at 30 px positive; the direct one is kept,
    // where accepting any direction would have taken the wrong-way step.
    let (w, b) = one(0.1, -2.0);
    let kept = second_step(w, b, 30.0, g.clone())[0];
    assert!(close(kept, act(0.1, -2.0, 30.0)) && kept > 0.0, "{kept}");
    let any = GuardConfig {
        moving_query_agreement: -1.0,
        ..g.clone()
    };
    assert!(second_step(w, b, 30.0, any)[0] < 0.0);
    // Too far: joint 1 moves 0.05 · tanh(0.1 · e_u), joint 2 a constant 0.05 · tanh(0.5). The
    // answer at 15 px, scaled by 60 / 15, would need 0.045 · 4 = 0.18 rad (more than twice the
    // bound): the direct answer is kept. Allowed to stretch further, the step is the nearer
    // answer scaled to the bound, and joint 2 shows the difference.
    let (w, b) = ([0.1, 0.0, 0.0], [0.0, 0.5, 0.0]);
    let far = second_step(w, b, 60.0, g.clone());
    assert!(close(far[0], act(0.1, 0.0, 60.0)), "{far:?}");
    assert!(close(far[1], act(0.0, 0.5, 0.0)), "{far:?}");
    let stretched = second_step(
        w,
        b,
        60.0,
        GuardConfig {
            moving_query_max_stretch: 10.0,
            ..g
        },
    );
    let k = 0.05 / act(0.1, 0.0, r);
    assert!(close(stretched[0], 0.05), "{stretched:?}");
    assert!(close(stretched[1], k * act(0.0, 0.5, 0.0)), "{stretched:?}");
}
