//! `visor act`.

use visor_core::algo::load_policy;

use crate::args::ActArgs;

pub fn run(a: ActArgs) -> anyhow::Result<()> {
    let p = load_policy(&a.policy)?;
    let action = p
        .act(&a.state)
        .map_err(|e| anyhow::anyhow!("--state: {e}"))?;
    let out = serde_json::json!({
        "arm": p.rig.arm.name,
        "action": action,
        "action_bound": p.action_bound,
        "step": p.step,
    });
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
