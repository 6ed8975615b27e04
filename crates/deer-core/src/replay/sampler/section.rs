//! A sampler's own settings, `[replay.NAME]`, defined in the sampler's file (a type implementing
//! [`Section`]) and registered by its line in the registry (`samplers!`, `section TYPE`): the
//! config's parsing, validation, documentation, defaults and a grid arm's token all come from that
//! one place.
//!
//! Each table is kept as its own type behind a trait object (so it serialises in its fields'
//! order, as the typed fields it replaced did), in the registry's order, and absent until set or
//! read by the run's sampler, so a config that does not use it serialises as it did before it
//! existed.

use std::any::Any;
use std::fmt::Debug;

use anyhow::{Result, bail};
use serde::de::{DeserializeOwned, MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{SECTIONS, SamplerKind};

/// A sampler's `[replay.NAME]` table.
pub trait Section:
    Serialize + DeserializeOwned + Default + Clone + Debug + PartialEq + Send + Sync + 'static
{
    /// Its table's name under `[replay]`.
    const NAME: &'static str;
    /// Each key's line for `deer config show`: (the key dotted from the top, what it means).
    const DOCS: &'static [(&'static str, &'static str)];
    /// A grid arm's token for the one key a sweep tunes, (letter, key): ('g', "alpha") reads `g16`
    /// as `replay.geom.alpha = 16`.
    const TOKEN: Option<(char, &'static str)> = None;
    /// Errors name the key and its valid values; `sampler` is the run's.
    fn validate(&self, sampler: SamplerKind) -> Result<()>;
}

/// A table's value with its type erased.
trait Table: erased_serde::Serialize + Debug + Send + Sync {
    fn boxed(&self) -> Box<dyn Table>;
    fn as_any(&self) -> &dyn Any;
    fn same(&self, other: &dyn Table) -> bool;
}

impl<T: Section> Table for T {
    fn boxed(&self) -> Box<dyn Table> {
        Box::new(self.clone())
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn same(&self, other: &dyn Table) -> bool {
        other.as_any().downcast_ref::<T>() == Some(self)
    }
}

erased_serde::serialize_trait_object!(Table);

/// A registered section, without its type (the registry's list, `SECTIONS`).
pub struct SectionInfo {
    pub name: &'static str,
    pub docs: &'static [(&'static str, &'static str)],
    pub token: Option<(char, &'static str)>,
    /// Its defaults, as a TOML table.
    pub defaults: fn() -> toml::Value,
    /// A value read as its type, defaults filled in (Err: why, naming the table).
    read: fn(toml::Value) -> Result<Box<dyn Table>>,
    /// Its value's `validate` (the defaults where absent).
    check: fn(Option<&dyn Table>, SamplerKind) -> Result<()>,
    default_table: fn() -> Box<dyn Table>,
}

impl SectionInfo {
    pub const fn of<T: Section>() -> SectionInfo {
        SectionInfo {
            name: T::NAME,
            docs: T::DOCS,
            token: T::TOKEN,
            defaults: || toml::Value::try_from(T::default()).expect("a section's defaults serialise"),
            read: read::<T>,
            check: check::<T>,
            default_table: || Box::new(T::default()),
        }
    }

    /// The registered section of a name.
    pub fn named(name: &str) -> Option<&'static SectionInfo> {
        SECTIONS.iter().find(|s| s.name == name)
    }
}

fn read<T: Section>(v: toml::Value) -> Result<Box<dyn Table>> {
    let t: T = v
        .try_into()
        .map_err(|e| anyhow::anyhow!("[replay.{}]: {e}", T::NAME))?;
    Ok(Box::new(t))
}

fn check<T: Section>(v: Option<&dyn Table>, sampler: SamplerKind) -> Result<()> {
    match v.and_then(|v| v.as_any().downcast_ref::<T>()) {
        Some(t) => t.validate(sampler),
        None => T::default().validate(sampler),
    }
}

/// The sections a `[replay]` table sets, in the registry's order (flattened into it).
#[derive(Debug, Default)]
pub struct Sections(Vec<(&'static str, Box<dyn Table>)>);

impl Clone for Sections {
    fn clone(&self) -> Sections {
        Sections(self.0.iter().map(|(n, t)| (*n, t.boxed())).collect())
    }
}

impl PartialEq for Sections {
    fn eq(&self, other: &Sections) -> bool {
        self.0.len() == other.0.len()
            && self
                .0
                .iter()
                .zip(&other.0)
                .all(|((a, x), (b, y))| a == b && x.same(y.as_ref()))
    }
}

impl Sections {
    /// `T`'s settings: those set, else its defaults.
    pub fn get<T: Section>(&self) -> T {
        self.table(T::NAME)
            .and_then(|t| t.as_any().downcast_ref::<T>())
            .cloned()
            .unwrap_or_default()
    }

    /// Set `T`'s settings.
    pub fn set<T: Section>(&mut self, v: T) {
        self.insert(T::NAME, Box::new(v));
    }

    /// Whether the table of `name` is set.
    pub fn has(&self, name: &str) -> bool {
        self.table(name).is_some()
    }

    /// Fill in the registered section `name` with its defaults where it is absent.
    pub fn or_defaults(&mut self, name: &str) {
        if let Some(s) = SectionInfo::named(name)
            && !self.has(name)
        {
            self.insert(s.name, (s.default_table)());
        }
    }

    /// Every registered section at its defaults.
    pub fn all_defaults() -> Sections {
        Sections(SECTIONS.iter().map(|s| (s.name, (s.default_table)())).collect())
    }

    /// Each registered section's `validate` (its defaults where absent).
    pub fn validate(&self, sampler: SamplerKind) -> Result<()> {
        SECTIONS
            .iter()
            .try_for_each(|s| (s.check)(self.table(s.name), sampler))
    }

    fn table(&self, name: &str) -> Option<&dyn Table> {
        self.0.iter().find(|(n, _)| *n == name).map(|(_, t)| t.as_ref())
    }

    fn insert(&mut self, name: &'static str, t: Box<dyn Table>) {
        self.0.retain(|(n, _)| *n != name);
        self.0.push((name, t));
        let rank = |n: &str| SECTIONS.iter().position(|s| s.name == n);
        self.0.sort_by_key(|(n, _)| rank(n));
    }

    /// A table's value set by name (the registered section's type reads it).
    fn set_named(&mut self, name: &str, v: toml::Value) -> Result<()> {
        let Some(s) = SectionInfo::named(name) else {
            let fields = crate::replay::ReplayConfig::KEYS.iter().copied();
            let valid: Vec<&str> = fields.chain(SECTIONS.iter().map(|s| s.name)).collect();
            bail!(
                "unknown field `{name}` in [replay], expected one of `{}`",
                valid.join("`, `")
            );
        };
        self.insert(s.name, (s.read)(v)?);
        Ok(())
    }
}

impl Serialize for Sections {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for Sections {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Sections, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Sections;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("the samplers' tables of [replay]")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Sections, A::Error> {
                let mut out = Sections::default();
                while let Some(k) = map.next_key::<String>()? {
                    let v: toml::Value = map.next_value()?;
                    out.set_named(&k, v).map_err(serde::de::Error::custom)?;
                }
                Ok(out)
            }
        }
        d.deserialize_map(V)
    }
}
