//! `deer report`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Run directories, or folders holding them (searched recursively)
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Folder for the figures, tables and report.md
    #[arg(long, default_value = "report")]
    out: PathBuf,
    /// A pre-registered family: DEER minus every group of these samplers (comma-separated, e.g.
    /// `per,deer-flat`), over every setting of the report, gets a Holm-adjusted p in Table 4
    #[arg(long, value_delimiter = ',')]
    holm: Vec<String>,
    /// A further member of the family, named as Table 4's difference column prints it, e.g.
    /// `--pair "deer [replay.deer.oracle=true] - deer"` (repeatable): a difference `--holm` cannot
    /// name, such as two groups of one sampler
    #[arg(long)]
    pair: Vec<String>,
}

pub fn report(a: ReportArgs) -> Result<ExitCode> {
    let holm = a
        .holm
        .iter()
        .map(|n| {
            deer::replay::SamplerKind::of_name(n).ok_or_else(|| {
                let all: Vec<&str> = deer::replay::SamplerKind::ALL.iter().map(|k| k.name()).collect();
                anyhow::anyhow!("--holm: unknown sampler '{n}' (one of {})", all.join(", "))
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let opts = deer::report::Options { holm, pairs: a.pair };
    let r = deer::report::report(&a.runs, &a.out, &opts)?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct FamilyArgs {
    /// Report folders (`deer report --holm ...` outputs), each with its Table 4
    #[arg(required = true)]
    reports: Vec<PathBuf>,
    /// Folder for family.md and family.csv
    #[arg(long)]
    out: PathBuf,
}

pub fn family(a: FamilyArgs) -> Result<ExitCode> {
    let t = deer::report::family::family(&a.reports)?;
    std::fs::create_dir_all(&a.out)?;
    deer::report::tables::write(&a.out, "family", &t)?;
    print!("{}", t.markdown());
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct SelectArgs {
    /// Run directories, or folders holding them: a sweep's OUT/<grid> or kept records
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The settings to rank, by name (`*` matches anything), e.g. 's4c+geom+*'
    #[arg(long, required = true, value_delimiter = ',')]
    arms: Vec<String>,
    /// Write the selection file here (else only print it)
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn select(a: SelectArgs) -> Result<ExitCode> {
    let sel = deer::report::select::select(&a.runs, &a.arms)?;
    let text = deer::report::select::lines(&sel);
    if let Some(out) = &a.out {
        deer::checkpoint::write_atomic(out, text.as_bytes())?;
    }
    print!("{text}");
    Ok(ExitCode::SUCCESS)
}
