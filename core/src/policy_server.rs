//! `visor serve-policy`: a trained policy answering state → action requests for a control loop
//! on another process or machine, over TCP, one JSON object per line each way.
//!
//! Protocol (documented in README, "Your own robot"):
//! - `{"state": [u, v, depth, u*, v*, depth*, q1, .., qn]}` → `{"action": [..]}`
//! - `{"states": [[..], [..]]}` → `{"actions": [[..], [..]]}` (a batch, one line)
//! - `{"op": "info"}` → arm, state layout, dimensions, action bound, training steps
//! - `{"op": "reset"}` → `{"reset": true}`: a new episode (controller mode only)
//! - an optional `"id"` (any JSON value) is echoed in the reply, for pipelined clients.
//!
//! By default the server is the bare policy, stateless, as `visor act`. With [`Mode::Controller`]
//! each connection is one control loop running visor's whole learned controller, as `visor eval`
//! runs it: the static-target step guard and aids (`control::policy`), which remember the episode,
//! and the step limits (action bound and the rig's joint limits), so the reply is the step to
//! command. A connection's memory lasts until it sends `reset` or closes.
//!
//! Every request gets exactly one reply line, in order. A bad one (not JSON, wrong length, a
//! non-finite number, a line over [`MAX_LINE`] bytes) gets `{"error": "..."}` and the
//! connection stays open: a control loop that sent one bad state must not lose its controller.
//! Lines are plain JSON rather than a binary framing: one 9-value state is about 150 bytes, and
//! the measured round trip on loopback is dominated by the two socket wake-ups, not by parsing
//! (README's latency table).

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use serde::Deserialize;
use serde_json::{Value, json};

use crate::algo::{FastActor, Policy};
use crate::control::{Bounded, Controller, PolicyController, StepLimits};

/// Longest request line accepted (bytes, newline excluded): a batch of about 400 states.
pub const MAX_LINE: usize = 64 * 1024;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    #[serde(default)]
    id: Option<Value>,
    #[serde(default)]
    op: Option<String>,
    #[serde(default)]
    state: Option<Vec<f64>>,
    #[serde(default)]
    states: Option<Vec<Vec<f64>>>,
}

/// What the server answers with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The bare policy, stateless: `visor act`'s action.
    Policy,
    /// visor's learned controller per connection: guard, static-target aids, step limits.
    Controller,
}

/// What one connection needs besides the policy: the vectorising forward pass (the same bits as
/// `visor act` and the controllers) and its buffers, or the connection's controller.
pub struct Session {
    actor: FastActor,
    controller: Option<Bounded<PolicyController>>,
    action: Vec<f64>,
}

impl Session {
    pub fn new(policy: &Policy) -> Self {
        Self::with_mode(policy, Mode::Policy)
    }

    pub fn with_mode(policy: &Policy, mode: Mode) -> Self {
        let controller = (mode == Mode::Controller).then(|| {
            let limits = crate::Rig::from_spec(policy.rig.clone())
                .map(|r| r.arm.controlled_limits())
                .unwrap_or_default();
            Bounded::new(
                PolicyController::new(policy.clone()),
                StepLimits::new(policy.action_bound as f64, limits),
            )
        });
        Session {
            actor: FastActor::new(policy),
            controller,
            action: vec![0.0; policy.action_dim()],
        }
    }

    fn act(&mut self, policy: &Policy, state: &[f64]) {
        match &mut self.controller {
            Some(c) => c.act(state, &mut self.action),
            None => self.actor.act(policy, state, &mut self.action, 1.0),
        }
    }
}

fn check_state(policy: &Policy, s: &[f64]) -> Result<(), String> {
    if s.len() != policy.state_dim() {
        return Err(format!(
            "state has {} values, this policy takes {} ({})",
            s.len(),
            policy.state_dim(),
            crate::env::state_layout(policy.action_dim())
        ));
    }
    if let Some(i) = s.iter().position(|v| !v.is_finite()) {
        return Err(format!("state[{i}] is not finite"));
    }
    Ok(())
}

fn error_reply(id: Option<Value>, msg: impl Into<String>) -> String {
    let mut v = json!({ "error": msg.into() });
    if let Some(id) = id {
        v["id"] = id;
    }
    v.to_string()
}

/// The reply line (without newline) to one request line. Pure: the fuzz target and the tests
/// call it directly.
pub fn handle_line(policy: &Policy, line: &[u8], session: &mut Session) -> String {
    let req: Request = match serde_json::from_slice(line) {
        Ok(r) => r,
        Err(e) => return error_reply(None, format!("not a valid request: {e}")),
    };
    let id = req.id;
    let mut reply = match (req.op.as_deref(), req.state, req.states) {
        (Some("info"), None, None) => json!({
            "arm": policy.rig.arm.name,
            "state_dim": policy.state_dim(),
            "action_dim": policy.action_dim(),
            "state_layout": crate::env::state_layout(policy.action_dim()),
            "action_bound": policy.action_bound,
            "training_steps": policy.step,
            "algo": format!("{:?}", policy.config.algo).to_lowercase(),
            "max_line": MAX_LINE,
            "mode": if session.controller.is_some() { "controller" } else { "policy" },
        }),
        (Some("reset"), None, None) => match &mut session.controller {
            Some(c) => {
                c.reset();
                json!({ "reset": true })
            }
            None => {
                return error_reply(
                    id,
                    "`reset` needs a controller server (visor serve-policy --controller); the bare policy keeps no state",
                );
            }
        },
        (Some(op), _, _) if op != "act" => {
            return error_reply(id, format!("unknown op `{op}` (ops: act, info, reset)"));
        }
        (_, Some(state), None) => {
            if let Err(e) = check_state(policy, &state) {
                return error_reply(id, e);
            }
            session.act(policy, &state);
            json!({ "action": session.action })
        }
        (_, None, Some(states)) => {
            let mut out = Vec::with_capacity(states.len());
            for (k, s) in states.iter().enumerate() {
                if let Err(e) = check_state(policy, s) {
                    return error_reply(id, format!("states[{k}]: {e}"));
                }
                session.act(policy, s);
                out.push(session.action.clone());
            }
            json!({ "actions": out })
        }
        (_, Some(_), Some(_)) => {
            return error_reply(id, "give `state` or `states`, not both");
        }
        (_, None, None) => {
            return error_reply(id, "a request needs `state`, `states` or `op`");
        }
    };
    if let Some(id) = id {
        reply["id"] = id;
    }
    reply.to_string()
}

/// Reads one line of at most `max` bytes into `buf`. `Ok(None)` at end of stream; an over-long
/// line is consumed to its newline and reported as `Ok(Some(false))`.
fn read_line(r: &mut impl BufRead, buf: &mut Vec<u8>, max: usize) -> std::io::Result<Option<bool>> {
    buf.clear();
    let mut too_long = false;
    loop {
        let avail = match r.fill_buf() {
            Ok(a) => a,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if avail.is_empty() {
            return Ok(if buf.is_empty() && !too_long {
                None
            } else {
                Some(!too_long)
            });
        }
        let (chunk, done) = match avail.iter().position(|&b| b == b'\n') {
            Some(i) => (&avail[..i], Some(i + 1)),
            None => (avail, None),
        };
        if !too_long {
            if buf.len() + chunk.len() > max {
                too_long = true;
                buf.clear();
            } else {
                buf.extend_from_slice(chunk);
            }
        }
        let used = done.unwrap_or(avail.len());
        r.consume(used);
        if done.is_some() {
            return Ok(Some(!too_long));
        }
    }
}

/// Serves one connection until the client closes it.
fn serve_client(policy: &Policy, mode: Mode, stream: TcpStream) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    let mut writer = stream.try_clone()?;
    let mut reader = BufReader::with_capacity(16 * 1024, stream);
    let mut session = Session::with_mode(policy, mode);
    let mut line = Vec::new();
    while let Some(ok) = read_line(&mut reader, &mut line, MAX_LINE)? {
        let mut reply = if ok {
            let trimmed = line.strip_suffix(b"\r").unwrap_or(&line);
            if trimmed.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            handle_line(policy, trimmed, &mut session)
        } else {
            error_reply(None, format!("request line over {MAX_LINE} bytes"))
        };
        reply.push('\n');
        writer.write_all(reply.as_bytes())?;
    }
    Ok(())
}

/// Accepts clients for as long as the process runs, one thread each, at most `max_clients` at
/// once (a client beyond that gets one error line and is closed).
pub fn serve(
    listener: TcpListener,
    policy: Arc<Policy>,
    mode: Mode,
    max_clients: usize,
) -> std::io::Result<()> {
    let active = Arc::new(AtomicUsize::new(0));
    loop {
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            // A client that reset before we accepted it, or a descriptor shortage: keep serving.
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        if active.load(Ordering::Acquire) >= max_clients {
            let mut s = stream;
            let _ = writeln!(
                s,
                "{}",
                error_reply(
                    None,
                    format!("server busy: {max_clients} clients connected")
                )
            );
            continue;
        }
        active.fetch_add(1, Ordering::AcqRel);
        let (policy, active) = (Arc::clone(&policy), Arc::clone(&active));
        std::thread::spawn(move || {
            let _ = serve_client(&policy, mode, stream);
            active.fetch_sub(1, Ordering::AcqRel);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn over_long_lines_are_consumed_and_reported() {
        let data = format!("{}\nok\n", "x".repeat(100));
        let mut r = std::io::BufReader::with_capacity(8, data.as_bytes());
        let mut buf = Vec::new();
        assert_eq!(read_line(&mut r, &mut buf, 50).unwrap(), Some(false));
        assert_eq!(read_line(&mut r, &mut buf, 50).unwrap(), Some(true));
        assert_eq!(buf, b"ok");
        assert_eq!(read_line(&mut r, &mut buf, 50).unwrap(), None);
    }
}
