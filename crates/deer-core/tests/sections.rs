//! The samplers' own tables (`[replay.geom]`, `[replay.ere]`, `[replay.share]`), each defined in its
//! sampler's file and registered by its registry line: read from JSON (the Python package's path)
//! with unknown keys refused by name, checked by their types, kept in the registry's order, filled
//! in for the sampler that reads them, and documented key by key.

use deer_core::replay::sampler::ere::EreConfig;
use deer_core::replay::sampler::geom::GeomConfig;
use deer_core::replay::sampler::share::ShareConfig;
use deer_core::replay::sampler::{SECTIONS, SectionInfo};
use deer_core::replay::{ReplayConfig, SamplerKind};

fn parse(json: &str) -> Result<ReplayConfig, String> {
    serde_json::from_str(json).map_err(|e| e.to_string())
}

#[test]
fn every_sampler_table_is_registered_once_with_its_reader() {
    let names: Vec<&str> = SECTIONS.iter().map(|s| s.name).collect();
    assert_eq!(names, ["geom", "ere", "share"]);
    for s in SECTIONS {
        let readers: Vec<SamplerKind> = SamplerKind::ALL
            .into_iter()
            .filter(|k| k.reads().last() == Some(&s.name))
            .collect();
        assert_eq!(readers.len(), 1, "{}: read by {readers:?}", s.name);
        assert!(
            !ReplayConfig::KEYS.contains(&s.name),
            "{} is also a field",
            s.name
        );
    }
}

#[test]
fn every_key_of_a_table_has_its_line_and_no_line_names_another() {
    for s in SECTIONS {
        let toml::Value::Table(keys) = (s.defaults)() else {
            panic!("{}'s defaults are not a table", s.name)
        };
        let documented: Vec<&str> = s.docs.iter().map(|d| d.0).collect();
        let want: Vec<String> = keys.keys().map(|k| format!("replay.{}.{k}", s.name)).collect();
        let mut got: Vec<String> = documented.iter().map(|d| d.to_string()).collect();
        got.sort();
        let mut want_sorted = want.clone();
        want_sorted.sort();
        assert_eq!(got, want_sorted, "{}", s.name);
        assert!(s.docs.iter().all(|d| !d.1.trim().is_empty()), "{}", s.name);
        if let Some((_, key)) = s.token {
            assert!(keys.contains_key(key), "{}'s token names no key {key}", s.name);
        }
    }
    let letters: Vec<char> = SECTIONS.iter().filter_map(|s| s.token.map(|t| t.0)).collect();
    let mut unique = letters.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(
        letters.len(),
        unique.len(),
        "two tables share a token letter: {letters:?}"
    );
}

#[test]
fn a_table_set_in_json_is_read_by_its_type_with_defaults_filled_in() {
    let c = parse(r#"{"sampler": "ere", "ere": {"eta": 0.99}}"#).unwrap();
    assert_eq!(
        c.section::<EreConfig>(),
        EreConfig {
            eta: 0.99,
            ..EreConfig::default()
        }
    );
    // absent: the defaults, and nothing written for it
    assert_eq!(c.section::<GeomConfig>(), GeomConfig::default());
    let out = serde_json::to_value(&c).unwrap();
    assert!(out.get("geom").is_none(), "{out}");
    assert_eq!(out["ere"]["c_min"], 5000, "{out}");
    // an integer where the type wants a float is read as the float (and written as one)
    let c = parse(r#"{"sampler": "geom", "geom": {"alpha": 8}}"#).unwrap();
    assert_eq!(c.section::<GeomConfig>().alpha, 8.0);
    assert_eq!(
        serde_json::to_string(&c.sections).unwrap(),
        r#"{"geom":{"alpha":8.0}}"#
    );
}

#[test]
fn unknown_keys_are_refused_by_name_with_the_valid_ones() {
    let e = parse(r#"{"sampler": "geom", "gemo": {"alpha": 8}}"#).unwrap_err();
    assert!(e.contains("unknown field `gemo`"), "{e}");
    for k in ["capacity", "sampler", "per", "la3p", "geom", "ere", "share"] {
        assert!(e.contains(&format!("`{k}`")), "{k} missing from: {e}");
    }
    let e = parse(r#"{"sampler": "geom", "geom": {"alhpa": 8}}"#).unwrap_err();
    assert!(e.contains("[replay.geom]") && e.contains("alhpa"), "{e}");
    let e = parse(r#"{"sampler": "geom", "geom": {"alpha": "x"}}"#).unwrap_err();
    assert!(e.contains("[replay.geom]"), "{e}");
}

#[test]
fn tables_keep_the_registry_order_whatever_order_they_are_set_in() {
    let mut c = ReplayConfig::default();
    c.sections.set(ShareConfig { from: "r".into() });
    c.sections.set(GeomConfig { alpha: 2.0 });
    c.sections.set(EreConfig::default());
    c.sections.set(GeomConfig { alpha: 3.0 }); // replaces, does not repeat
    let out = serde_json::to_string(&c.sections).unwrap();
    assert_eq!(
        out,
        r#"{"geom":{"alpha":3.0},"ere":{"eta":0.996,"c_min":5000,"horizon":1000},"share":{"from":"r"}}"#
    );
    let back: ReplayConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
}

#[test]
fn the_sampler_s_own_table_is_filled_in_and_validated_for_it_alone() {
    for kind in SamplerKind::ALL {
        let c = ReplayConfig {
            sampler: kind,
            ..ReplayConfig::default()
        }
        .with_read_sections();
        for s in SECTIONS {
            let reads = kind.reads().contains(&s.name);
            assert_eq!(c.sections.has(s.name), reads, "{} / {}", kind.name(), s.name);
        }
    }
    // a table's validate runs with the run's sampler: share's `from` is required by deer-share only
    let share = |kind| ReplayConfig {
        sampler: kind,
        ..ReplayConfig::default()
    };
    assert!(share(SamplerKind::Uniform).validate().is_ok());
    let e = share(SamplerKind::DeerShare).validate().unwrap_err().to_string();
    assert!(e.contains("replay.share.from"), "{e}");
    assert!(
        SectionInfo::named("per").is_none(),
        "per is a field, not a sampler's table"
    );
}
