//! The non-stationary physics schedule: friction and damping scales that change at set global steps.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// Multipliers relative to the model's default sliding friction and dof damping.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhysicsScale {
    pub friction: f64,
    pub damping: f64,
}

impl PhysicsScale {
    pub const DEFAULT: PhysicsScale = PhysicsScale {
        friction: 1.0,
        damping: 1.0,
    };

    /// Parse `friction=X,damping=Y` (either may be left out; each defaults to 1).
    pub fn parse(s: &str) -> Result<PhysicsScale> {
        let mut p = PhysicsScale::DEFAULT;
        let mut seen: Vec<&str> = Vec::new();
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if s.trim().is_empty() {
            return Ok(p);
        }
        for part in parts {
            if part.is_empty() {
                bail!("physics '{s}': an empty item between commas (expected friction=X,damping=Y)");
            }
            let Some((k, v)) = part.split_once('=') else {
                bail!("physics '{part}': expected key=value with key friction or damping");
            };
            let v: f64 = v
                .trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("physics {k}: '{v}' is not a number"))?;
            if seen.contains(&k.trim()) {
                bail!("physics '{s}': {} is given twice", k.trim());
            }
            seen.push(k.trim());
            match k.trim() {
                "friction" => p.friction = v,
                "damping" => p.damping = v,
                other => bail!("physics: unknown key '{other}'; valid keys: friction, damping"),
            }
        }
        p.validate("physics")?;
        Ok(p)
    }

    pub fn validate(&self, what: &str) -> Result<()> {
        for (name, v) in [("friction", self.friction), ("damping", self.damping)] {
            if !v.is_finite() || v < 0.0 {
                bail!("{what}: {name} scale must be a finite number >= 0, got {v}");
            }
        }
        Ok(())
    }

    /// Within the range where the task's simulation stays stable: friction up to x100 (contacts
    /// saturate well before: x1e5 changed nothing further in any task) and damping up to the task's
    /// `max_damping_scale`.
    pub fn check_for(&self, task: crate::env::Task, what: &str) -> Result<()> {
        self.validate(what)?;
        let max_d = task.spec().max_damping_scale;
        if self.friction > MAX_FRICTION_SCALE {
            bail!(
                "{what}: friction scale {} is above {MAX_FRICTION_SCALE} (the range this trainer supports)",
                self.friction
            );
        }
        let (friction_acts, damping_acts) = super::sim::scales_act(task)?;
        let cannot = |name: &str| {
            anyhow::anyhow!(
                "{what}: a {name} scale cannot act on {}: {}; choose the other scale",
                task.name(),
                match name {
                    "friction" => "none of its geoms can touch another (contype / conaffinity in its MJCF)",
                    _ => "none of its joints has damping",
                }
            )
        };
        if self.friction != 1.0 && !friction_acts {
            return Err(cannot("friction"));
        }
        if self.damping != 1.0 && !damping_acts {
            return Err(cannot("damping"));
        }
        if self.damping > max_d {
            bail!(
                "{what}: damping scale {} is above {max_d}, the largest at which {}'s simulation stays stable",
                self.damping,
                task.name()
            );
        }
        Ok(())
    }
}

/// The largest friction scale accepted (see `PhysicsScale::check_for`).
pub const MAX_FRICTION_SCALE: f64 = 100.0;

/// When a scheduled change reaches a running env copy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ApplyMode {
    /// At each copy's next episode boundary (the default: no episode mixes two physics).
    #[default]
    Boundary,
    /// At once, mid-episode.
    Immediate,
}

/// One `[[env.changes]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsChange {
    pub at_step: u64,
    #[serde(default = "one")]
    pub friction_scale: f64,
    #[serde(default = "one")]
    pub damping_scale: f64,
}

fn one() -> f64 {
    1.0
}

/// The whole schedule; phase 0 is the default physics, phase i follows the i-th change.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PhysicsSchedule {
    pub changes: Vec<PhysicsChange>,
    pub apply: ApplyMode,
}

impl PhysicsSchedule {
    pub fn new(changes: Vec<PhysicsChange>, apply: ApplyMode) -> Result<PhysicsSchedule> {
        for (i, c) in changes.iter().enumerate() {
            PhysicsScale {
                friction: c.friction_scale,
                damping: c.damping_scale,
            }
            .validate(&format!("env.changes[{i}]"))?;
            if i > 0 && c.at_step <= changes[i - 1].at_step {
                bail!(
                    "env.changes[{i}].at_step = {} must be greater than the previous change's ({})",
                    c.at_step,
                    changes[i - 1].at_step
                );
            }
        }
        Ok(PhysicsSchedule { changes, apply })
    }

    /// The phase in force once `global_step` env steps have been taken.
    pub(crate) fn phase_at(&self, global_step: u64) -> usize {
        self.changes
            .iter()
            .take_while(|c| c.at_step <= global_step)
            .count()
    }

    pub fn scale(&self, phase: usize) -> PhysicsScale {
        match phase {
            0 => PhysicsScale::DEFAULT,
            p => {
                let c = &self.changes[p - 1];
                PhysicsScale {
                    friction: c.friction_scale,
                    damping: c.damping_scale,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_follow_steps() {
        let s = PhysicsSchedule::new(
            vec![
                PhysicsChange {
                    at_step: 100,
                    friction_scale: 2.0,
                    damping_scale: 1.0,
                },
                PhysicsChange {
                    at_step: 250,
                    friction_scale: 0.5,
                    damping_scale: 3.0,
                },
            ],
            ApplyMode::Boundary,
        )
        .unwrap();
        assert_eq!(s.phase_at(0), 0);
        assert_eq!(s.phase_at(99), 0);
        assert_eq!(s.phase_at(100), 1);
        assert_eq!(s.phase_at(249), 1);
        assert_eq!(s.phase_at(250), 2);
        assert_eq!(
            s.scale(2),
            PhysicsScale {
                friction: 0.5,
                damping: 3.0
            }
        );
    }

    #[test]
    fn bad_schedules_are_errors() {
        let c = |at, f| PhysicsChange {
            at_step: at,
            friction_scale: f,
            damping_scale: 1.0,
        };
        assert!(PhysicsSchedule::new(vec![c(10, 1.0), c(10, 2.0)], ApplyMode::Boundary).is_err());
        let e = PhysicsSchedule::new(vec![c(10, f64::NAN)], ApplyMode::Boundary).unwrap_err();
        assert!(e.to_string().contains("env.changes[0]"), "{e}");
        assert!(PhysicsScale::parse("friction=2,damping=0.5").is_ok());
        assert!(
            PhysicsScale::parse("frction=2")
                .unwrap_err()
                .to_string()
                .contains("valid keys")
        );
        assert!(PhysicsScale::parse("friction=-1").is_err());
    }
}
