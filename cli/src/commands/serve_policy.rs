//! `visor serve-policy`.

use std::net::TcpListener;
use std::sync::Arc;

use anyhow::Context;
use visor_core::algo::load_policy;
use visor_core::policy_server;

use crate::args::ServePolicyArgs;

pub fn run(a: ServePolicyArgs) -> anyhow::Result<()> {
    let policy = load_policy(&a.policy).with_context(|| format!("{}", a.policy.display()))?;
    if a.max_clients == 0 {
        anyhow::bail!("--max-clients must be at least 1");
    }
    let listener = TcpListener::bind((a.host.as_str(), a.port))
        .with_context(|| format!("--host {} --port {}: cannot listen", a.host, a.port))?;
    let addr = listener.local_addr()?;
    println!(
        "serving {} {}(arm {}, state [{}]) on {addr}",
        a.policy.display(),
        if a.controller { "as a controller " } else { "" },
        policy.rig.arm.name,
        visor_core::env::state_layout(policy.action_dim())
    );
    policy_server::serve(
        listener,
        Arc::new(policy),
        if a.controller {
            policy_server::Mode::Controller
        } else {
            policy_server::Mode::Policy
        },
        a.max_clients,
    )?;
    Ok(())
}
