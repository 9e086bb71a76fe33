//! Where a policy came from, and the policy a run deploys: the provenance written into every
//! policy file (seed, counters, config, commit, every session's command line).

use super::Progress;
use crate::config::Config;
use crate::env::SimParams;
use crate::sac::policy::Policy;
use crate::sac::Sac;
use std::collections::HashMap;

/// The deployed policy of a learner: its averaged actor with the run's action scale, trimmed
/// when the recipe says so (`train.trim_policy`), and where it came from (`commit`: the
/// source it was trained with). What every policy file of a run holds, and what the
/// training-time evaluation runs.
pub fn deployed_policy(
    sac: &Sac,
    sim: &SimParams,
    config: &Config,
    p: &Progress,
    commit: String,
) -> Policy {
    let provenance = HashMap::from([
        ("seed".into(), config.seed.to_string()),
        ("env_steps".into(), p.env_steps.to_string()),
        ("updates".into(), p.updates.to_string()),
        ("wall_minutes".into(), format!("{:.2}", p.wall_secs / 60.0)),
        ("config".into(), toml::to_string(config).unwrap_or_default()),
        ("commit".into(), commit),
        ("sessions".into(), p.sessions.join("\n")),
    ]);
    let policy = Policy::new(
        sac.actor_avg.clone(),
        sim,
        config.sac.action_scale.map(|x| x as f32),
        provenance,
    );
    if config.train.trim_policy {
        policy
            .trimmed(sim)
            .expect("Config::validate refuses trim_policy for layouts that cannot be trimmed")
    } else {
        policy
    }
}

/// One line of `Progress::sessions`: the commit a session ran, the update it started from, its
/// command line. [`session_commit`] reads the commit back.
pub fn session_line(commit: &str, from_update: u64, argv: &[String]) -> String {
    format!(
        "commit {commit} from update {from_update}: {}",
        argv.join(" ")
    )
}

/// The commit of a [`session_line`].
pub fn session_commit(line: &str) -> Option<&str> {
    line.strip_prefix("commit ")?
        .split_once(' ')
        .map(|(c, _)| c)
}

/// The source commit of the working directory (`git rev-parse`, "+dirty" with uncommitted
/// changes to tracked files), or "unknown" outside a git checkout. Asked of git once per
/// process: every checkpoint's provenance reuses it.
pub fn source_commit() -> String {
    static COMMIT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    COMMIT
        .get_or_init(|| {
            let git = |args: &[&str]| {
                std::process::Command::new("git")
                    .args(args)
                    .output()
                    .ok()
                    .filter(|o| o.status.success())
                    .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
            };
            match git(&["rev-parse", "--short=12", "HEAD"]) {
                Some(c) => {
                    let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                        .is_some_and(|s| !s.is_empty());
                    if dirty {
                        format!("{c}+dirty")
                    } else {
                        c
                    }
                }
                None => "unknown".into(),
            }
        })
        .clone()
}
