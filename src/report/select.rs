//! `deer select`: the selection rule of the evidence study's calibrations. Each setting's mean
//! `after` (Table 3's window: the mean per-step return from the first change to the run's end) over
//! its runs, best first, as the lines `MEAN SEEDS NAME` a selection file holds (a grid's
//! `{ selection = FILE }` arm reads the first line's NAME).
//!
//! A run's setting name is its arm's: the name of a sweep's run directory without its `__s<seed>`
//! (`OUT/<grid>/<arm>__s<seed>/`), or the folder above a kept record's `s<seed>/`
//! (`docs/results/runs/TASK/<arm>/s<seed>/<run>/`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// A run directory's setting name (None when its path follows neither layout).
pub fn arm_of(dir: &Path) -> Option<String> {
    let name = dir.file_name()?.to_str()?;
    let is_seed = |s: &str| {
        s.strip_prefix('s')
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
    };
    if let Some((arm, seed)) = name.rsplit_once("__")
        && is_seed(seed)
    {
        return Some(arm.to_string());
    }
    let seed_dir = dir.parent()?;
    match is_seed(seed_dir.file_name()?.to_str()?) {
        true => Some(seed_dir.parent()?.file_name()?.to_str()?.to_string()),
        false => None,
    }
}

/// Whether `name` matches `pattern`, whose `*`s stand for any run of characters.
pub fn matches(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if parts.len() == 1 {
        return name == pattern;
    }
    if !name.starts_with(first)
        || !name[first.len()..].ends_with(last)
        || name.len() < first.len() + last.len()
    {
        return false;
    }
    let mut rest = &name[first.len()..name.len() - last.len()];
    for p in &parts[1..parts.len() - 1] {
        match rest.find(p) {
            Some(i) => rest = &rest[i + p.len()..],
            None => return false,
        }
    }
    true
}

/// Each matching setting's mean `after` and its number of runs, best first (ties by name).
pub fn select(paths: &[PathBuf], patterns: &[String]) -> Result<Vec<(f64, usize, String)>> {
    let (groups, skipped) = super::load_groups(paths)?;
    if let Some((d, why)) = skipped.first() {
        bail!("{}: {why} (a selection reads every run it is given)", d.display());
    }
    let mut by_arm: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in groups.values().flatten() {
        let Some(arm) = arm_of(&r.dir) else {
            bail!(
                "{}: not a sweep's ARM__s<seed> run nor a kept record's ARM/s<seed>/RUN",
                r.dir.display()
            );
        };
        if !patterns.iter().any(|p| matches(p, &arm)) {
            continue;
        }
        let Some(a) = super::adaptation::of_run(r) else {
            bail!(
                "{}: no `after` (no physics change, or no episode after it)",
                r.dir.display()
            );
        };
        by_arm.entry(arm).or_default().push(a.after);
    }
    if by_arm.is_empty() {
        bail!("no run's setting matches {}", patterns.join(", "));
    }
    let mut out: Vec<(f64, usize, String)> = by_arm
        .into_iter()
        .map(|(arm, v)| (v.iter().sum::<f64>() / v.len() as f64, v.len(), arm))
        .collect();
    out.sort_by(|a, b| b.0.total_cmp(&a.0).then_with(|| a.2.cmp(&b.2)));
    Ok(out)
}

/// The lines of a selection file.
pub fn lines(sel: &[(f64, usize, String)]) -> String {
    sel.iter()
        .map(|(m, n, name)| format!("{m:.1} {n} {name}\n"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setting_names_come_from_both_layouts_and_patterns_match() {
        let sweep = Path::new("runs/sweep/g/s4c+geom+g4__s3");
        assert_eq!(arm_of(sweep).as_deref(), Some("s4c+geom+g4"));
        let kept = Path::new("docs/results/runs/halfcheetah/s4c+ere+e0.996/s2/s4c+ere+e0.996__s2");
        assert_eq!(arm_of(kept).as_deref(), Some("s4c+ere+e0.996"));
        let kept_old = Path::new(
            "docs/results/runs/halfcheetah/m2+uniform/s20/half-cheetah-v4__sac__uniform__branch__s20__17",
        );
        assert_eq!(arm_of(kept_old).as_deref(), Some("m2+uniform"));
        assert_eq!(arm_of(Path::new("runs/x")), None);
        assert!(matches("s4c+geom+*", "s4c+geom+g16"));
        assert!(!matches("s4c+geom+*", "s4c+ere+e0.994"));
        assert!(matches("*+ere+*", "s4c+ere+e0.994"));
        assert!(matches("a*b*c", "axxbyyc") && !matches("a*b*c", "axxcyyb"));
        assert!(matches("exact", "exact") && !matches("exact", "exactly"));
    }
}
