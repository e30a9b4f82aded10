//! `springwatch iox2-config --prefix P [--output FILE]`: the iceoryx2 configuration of a prefix,
//! so that iceoryx2's own tools (`iox2 node list`, `iox2 service list`) see its nodes and services.
//!
//! springwatch builds its iceoryx2 `Config` in code (`IpcSettings::config`: the prefix's
//! shared-memory file prefix and root path) and never reads a config file. `iox2` has no config
//! option and reads only a file: without one it looks under iceoryx2's default prefix and root
//! path and finds nothing of springwatch's. This writes that very `Config`, serialised through
//! serde from iceoryx2's own type (as `iox2 config generate` writes the defaults), so the file
//! always loads back to the `Config` the pipeline's processes use; no key is spelled out here.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings};

/// Where the `iox2` tools look for their configuration (iceoryx2 0.10 `Config::global_config`),
/// shown under `--help`.
const IOX2_CONFIG_LOOKUP: &str = "\
Where iox2 reads its configuration (iceoryx2 0.10; it has no option or variable for it), first found wins:
  1. config/iceoryx2.toml, relative to the directory iox2 is started in
  2. ~/.config/iceoryx2/iceoryx2.toml, ~ being the home directory of the user running iox2 (from the user database, not $HOME)
  3. /etc/iceoryx2/iceoryx2.toml (for every iceoryx2 program of the machine)
e.g.: springwatch iox2-config --prefix plant --output ~/.config/iceoryx2/iceoryx2.toml

Run iox2 as the user that runs the pipeline: a prefix's shared memory and files are owner-only.
The root path written is under this command's temporary directory ($TMPDIR, else /tmp), as in
the pipeline's processes: run it with the same TMPDIR as they have (systemd units: none).";

#[derive(Debug, clap::Args)]
#[command(after_help = IOX2_CONFIG_LOOKUP)]
pub struct Iox2ConfigArgs {
    /// The pipeline's iceoryx2 prefix (its processes' `--prefix`; SPRINGWATCH_PREFIX of the units).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Write to this file instead of standard output (its directory is created; an existing file is
    /// replaced).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

pub fn run(args: &Iox2ConfigArgs) -> anyhow::Result<()> {
    let toml = config_toml(&args.prefix)?;
    match &args.output {
        Some(path) => write_config_file(path, &toml),
        None => std::io::stdout()
            .lock()
            .write_all(toml.as_bytes())
            .context("writing the iceoryx2 configuration to standard output"),
    }
}

/// The TOML of the iceoryx2 `Config` that the pipeline's processes on `prefix` use, after a
/// comment line saying which prefix it is for (a file in `~/.config` outlives the shell that
/// wrote it).
pub fn config_toml(prefix: &str) -> anyhow::Result<String> {
    let config = IpcSettings::new(prefix)?.config()?;
    let body = toml::to_string_pretty(&config).context("serialising the iceoryx2 configuration")?;
    Ok(format!(
        "# iceoryx2 configuration of springwatch prefix `{prefix}`: written by `springwatch iox2-config --prefix {prefix}` (springwatch {}).\n{body}",
        env!("CARGO_PKG_VERSION")
    ))
}

fn write_config_file(path: &Path, toml: &str) -> anyhow::Result<()> {
    // `~/.config/iceoryx2/` does not exist until something puts a file there.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the directory {} for {}", dir.display(), path.display()))?;
    }
    std::fs::write(path, toml).with_context(|| format!("writing the iceoryx2 configuration to {}", path.display()))
}
