//! `springwatch hmi-user NAME`: a users-file entry for the HMI, with the password (read from
//! standard input, never from the command line) hashed with argon2id.

use std::io::BufRead;

use anyhow::{Context, bail};

#[derive(Debug, clap::Args)]
pub struct HmiUserArgs {
    /// The operator's name (journalled with every action).
    pub name: String,
}

pub fn run(args: &HmiUserArgs) -> anyhow::Result<()> {
    if args.name.is_empty() || args.name.len() > 32 || args.name.chars().any(char::is_control) {
        bail!("`{}`: a user name is 1–32 bytes, no control characters", args.name);
    }
    eprintln!("password for {} (one line on standard input):", args.name);
    let mut password = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut password)
        .context("reading the password")?;
    let password = password.trim_end_matches(['\r', '\n']);
    if password.len() < 8 {
        bail!("the password must have at least 8 characters");
    }
    let hash = springwatch_hmi::auth::hash_password(password).map_err(anyhow::Error::msg)?;
    println!(
        "[[user]]\nname = \"{}\"\npassword_hash = \"{hash}\"",
        args.name.replace('"', "\\\"")
    );
    Ok(())
}
