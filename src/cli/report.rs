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
}

pub fn report(a: ReportArgs) -> Result<ExitCode> {
    let r = deer::report::report(&a.runs, &a.out)?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(ExitCode::SUCCESS)
}
