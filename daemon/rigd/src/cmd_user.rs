//! `rigd user`: the operator accounts of a data folder (`<data>/users.json`, argon2id hashes).
//! Once one exists, the HTTP API requires logins and may listen beyond loopback (restart
//! `rigd serve` after creating the first account).
//!
//! ```text
//! rigd user add ada --role admin --data /var/lib/rigd     # prompts twice (no echo)
//! printf '%s\n' "$PW" | rigd user add otto --role operator --password-stdin
//! rigd user list
//! rigd user remove otto
//! ```

use anyhow::{Context, Result, bail};
use rig_store::{UserName, UserRole, UsersFile};
use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;

/// `rigd user` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: UserCommand,
}

#[derive(Debug, clap::Subcommand)]
enum UserCommand {
    /// Create an account, or give an existing one a new password and role.
    Add {
        /// Login name (1–32 of a-z, 0-9, '.', '_', '-').
        name: String,
        /// `operator` (capture and review) or `admin` (also delete and calibrate).
        #[arg(long, value_parser = parse_role)]
        role: UserRole,
        /// Data folder of the daemon (as `rigd serve --data`).
        #[arg(long, default_value = "rigd-data")]
        data: PathBuf,
        /// Read the password from the first line of stdin instead of prompting.
        #[arg(long)]
        password_stdin: bool,
    },
    /// List the accounts and their roles.
    List {
        /// Data folder of the daemon.
        #[arg(long, default_value = "rigd-data")]
        data: PathBuf,
    },
    /// Remove an account.
    Remove {
        /// Login name.
        name: String,
        /// Data folder of the daemon.
        #[arg(long, default_value = "rigd-data")]
        data: PathBuf,
    },
}

fn parse_role(s: &str) -> Result<UserRole, String> {
    s.parse().map_err(|e: rig_store::UsersError| e.to_string())
}

/// Runs `rigd user ...`.
pub fn run(args: &Args) -> Result<()> {
    match &args.command {
        UserCommand::Add {
            name,
            role,
            data,
            password_stdin,
        } => {
            let name = UserName::new(name.clone())?;
            let password = if *password_stdin || !std::io::stdin().is_terminal() {
                read_line_from_stdin()?
            } else {
                let first = prompt_hidden(&format!("Password for {name}: "))?;
                let second = prompt_hidden("Again: ")?;
                if first != second {
                    bail!("the passwords differ");
                }
                first
            };
            rig_web::add_user(data, &name, *role, &password)
                .with_context(|| format!("cannot add {name} in {}", data.display()))?;
            println!(
                "{name} ({role}) saved in {}",
                UsersFile::new(data).path().display()
            );
        }
        UserCommand::List { data } => {
            for user in UsersFile::new(data).load()? {
                println!("{}\t{}", user.name, user.role);
            }
        }
        UserCommand::Remove { name, data } => {
            let name = UserName::new(name.clone())?;
            if !UsersFile::new(data).remove(&name)? {
                bail!("no account {name} in {}", data.display());
            }
            println!("{name} removed");
        }
    }
    Ok(())
}

/// The first line of stdin without its line ending (a password piped in).
pub(crate) fn read_line_from_stdin() -> Result<String> {
    let mut line = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut line)
        .context("cannot read the password from stdin")?;
    Ok(line.trim_end_matches(['\r', '\n']).to_owned())
}

/// Prompts on stderr and reads a line from the terminal with echo off (restored afterwards).
fn prompt_hidden(prompt: &str) -> Result<String> {
    use rustix::termios::{LocalModes, OptionalActions, tcgetattr, tcsetattr};
    let stdin = std::io::stdin();
    eprint!("{prompt}");
    std::io::stderr().flush().ok();
    let saved = tcgetattr(&stdin).context("cannot read the terminal settings")?;
    let mut hidden = saved.clone();
    hidden.local_modes.remove(LocalModes::ECHO);
    tcsetattr(&stdin, OptionalActions::Now, &hidden).context("cannot turn echo off")?;
    let line = read_line_from_stdin();
    let restored = tcsetattr(&stdin, OptionalActions::Now, &saved);
    eprintln!();
    restored.context("cannot restore the terminal settings")?;
    line
}
