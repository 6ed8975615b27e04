//! Which code made a run. Every start of a run (fresh, resumed or branched) appends one line to its
//! directory's `provenance.jsonl`: the commit the binary was built from, whether the code it was
//! built from differed from that commit (in the paths `build.rs` names, `CODE_PATHS`), the binary's
//! build id (the CRC-32 of the executable and its length: the same
//! build has the same id on every machine it is copied to), the version, how the segment started
//! and at which env step. `deer report` lists the builds behind each group and warns when a group
//! mixes them.

use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::run_dir::PROVENANCE;

/// One build of `deer`.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Build {
    /// The commit (40 hex digits), or "unknown" when built outside a git checkout.
    pub commit: String,
    /// The code differed from the commit when it was built.
    pub dirty: bool,
    /// `crc32:<8 hex digits>:<bytes>` of the executable.
    pub build_id: String,
    pub version: String,
}

impl Build {
    /// A short name for tables: the commit's first 10 digits (`+dirty`), and the build id.
    pub fn short(&self) -> String {
        let c = &self.commit[..self.commit.len().min(10)];
        let dirty = if self.dirty { "+dirty" } else { "" };
        format!("{c}{dirty} ({})", self.build_id)
    }
}

/// One segment of a run: the build that ran it, how it started and where.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    #[serde(flatten)]
    pub build: Build,
    /// "fresh", "resume" or "branch".
    pub start: String,
    /// The env step the segment started at.
    pub at_step: u64,
    /// Seconds since the Unix epoch at its start.
    pub unix_time: u64,
    /// The run directory's layout version it wrote (`run_dir::FORMAT`; absent before it was kept).
    #[serde(default)]
    pub format: Option<u32>,
    /// The processor it ran on (absent before it was kept): the matrix kernels, and so a seed's
    /// numbers, differ between SIMD levels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<Cpu>,
}

/// A processor as far as a run's numbers go: its model name and the SIMD level the matrix kernels
/// dispatch to (`simd_level`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cpu {
    pub model: String,
    pub simd: String,
}

impl Cpu {
    /// This machine's.
    pub fn this() -> Cpu {
        Cpu {
            model: cpu_model(),
            simd: simd_level().to_string(),
        }
    }

    /// `model (simd)`, for tables.
    pub fn short(&self) -> String {
        format!("{} ({})", self.model, self.simd)
    }
}

/// The model name `/proc/cpuinfo` gives (its first `model name`), or the architecture.
fn cpu_model() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    info.lines()
        .find_map(|l| {
            l.strip_prefix("model name")?
                .split_once(':')
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// The SIMD level the gemm kernels (gemm through pulp, burn-flex's x86-v4 build) dispatch to on
/// this processor: `avx512` where AVX-512 F/BW/CD/DQ/VL are all present, `avx2` with AVX2 and FMA,
/// else `scalar` (other architectures: their name).
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        let v4 = is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512cd")
            && is_x86_feature_detected!("avx512dq")
            && is_x86_feature_detected!("avx512vl");
        if v4 {
            return "avx512";
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return "avx2";
        }
        "scalar"
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH
    }
}

/// The paths whose uncommitted changes make a build dirty (`build.rs` names them), space-separated.
pub const CODE_PATHS: &str = env!("DEER_CODE_PATHS");

/// The running binary's build (its id is computed once per process).
pub fn this_build() -> Result<&'static Build> {
    static BUILD: OnceLock<Build> = OnceLock::new();
    if let Some(b) = BUILD.get() {
        return Ok(b);
    }
    let exe = std::env::current_exe().context("provenance: the path of the running executable")?;
    let bytes = std::fs::read(&exe).with_context(|| format!("provenance: reading {}", exe.display()))?;
    let build = Build {
        commit: env!("DEER_GIT_COMMIT").to_string(),
        dirty: env!("DEER_GIT_DIRTY") == "true",
        build_id: build_id(&bytes),
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    Ok(BUILD.get_or_init(|| build))
}

/// The build id of an executable's bytes.
pub fn build_id(bytes: &[u8]) -> String {
    format!("crc32:{:08x}:{}", crc32fast::hash(bytes), bytes.len())
}

/// Append this process's segment to `dir`'s provenance (`start`: fresh, resume or branch).
pub fn append(dir: &Path, start: &str, at_step: u64) -> Result<()> {
    let seg = Segment {
        build: this_build()?.clone(),
        start: start.into(),
        at_step,
        unix_time: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_secs(),
        format: Some(crate::run_dir::FORMAT),
        cpu: Some(Cpu::this()),
    };
    let path = dir.join(PROVENANCE);
    let mut f = crate::files::open_for_writing(
        &path,
        std::fs::OpenOptions::new().create(true).append(true),
        "provenance",
    )?;
    writeln!(f, "{}", serde_json::to_string(&seg)?).with_context(|| format!("writing {}", path.display()))
}

/// A run directory's segments, oldest first (none for a run written before provenance was kept); a
/// run a newer deer wrote (a layout version past `run_dir::FORMAT`) is refused naming both.
pub fn read(dir: &Path) -> Result<Vec<Segment>> {
    let segments = read_segments(dir)?;
    if let Some(f) = segments.iter().filter_map(|s| s.format).max()
        && f > crate::run_dir::FORMAT
    {
        anyhow::bail!(
            "{}: written by a newer deer (run-directory format {f}; this deer reads up to {})",
            dir.join(PROVENANCE).display(),
            crate::run_dir::FORMAT
        );
    }
    Ok(segments)
}

fn read_segments(dir: &Path) -> Result<Vec<Segment>> {
    let path = dir.join(PROVENANCE);
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = crate::csvio::read_text(&path, "provenance")?;
    // a line cut short by a kill mid-write (no newline after it) is no segment
    let whole = match text.ends_with('\n') {
        true => text.as_str(),
        false => text.rsplit_once('\n').map_or("", |(head, _)| head),
    };
    whole
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("{}: line {}", path.display(), i + 1)))
        .collect()
}
