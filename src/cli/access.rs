//! How a command gets into the data directory: the site passphrase (encrypted directories),
//! then the account's sign-in, both from the terminal or, for scripts, from the environment.
//!
//! The result is a [`DataDir`] that carries the keys and the session, so every command opens
//! its store exactly as before (`Store::open(data_dir)`) and the store enforces the account's
//! role. Commands that only read files named on the command line never come here.

use std::io::{BufRead, Write};

use anyhow::{bail, Context};

use crate::store::{DataDir, Store, StoreError};

/// The account's password, for scripts.
pub const PASSWORD_ENV: &str = "AIRWAY_BOOTH_PASSWORD";
/// The site passphrase, for scripts.
pub const PASSPHRASE_ENV: &str = "AIRWAY_BOOTH_PASSPHRASE";
/// A new site passphrase (`db passphrase`), for scripts.
pub const NEW_PASSPHRASE_ENV: &str = "AIRWAY_BOOTH_NEW_PASSPHRASE";

/// A secret from `env` when set, else typed on the terminal without echo (twice when
/// `confirm`, for a new secret). Never printed.
pub fn secret(env: &str, prompt: &str, confirm: bool) -> anyhow::Result<String> {
    if let Some(value) = std::env::var_os(env) {
        return value
            .into_string()
            .map_err(|_| anyhow::anyhow!("{env} is not valid UTF-8"));
    }
    let first = read_hidden(prompt, env)?;
    if confirm && read_hidden("again: ", env)? != first {
        bail!("the two entries differ");
    }
    Ok(first)
}

/// Reads one line from the controlling terminal with echo off (termios), restoring the
/// terminal afterwards even when reading fails.
fn read_hidden(prompt: &str, env: &str) -> anyhow::Result<String> {
    use std::os::fd::AsRawFd;
    let tty = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open("/dev/tty")
        .with_context(|| format!("no terminal to ask for it: set {env}"))?;
    let fd = tty.as_raw_fd();
    // SAFETY: termios is plain data; tcgetattr fills it for a valid open descriptor.
    let mut original: libc::termios = unsafe { std::mem::zeroed() };
    // SAFETY: fd is open for the lifetime of `tty`.
    if unsafe { libc::tcgetattr(fd, &mut original) } != 0 {
        bail!("{}: not a terminal: set {env}", "/dev/tty");
    }
    let mut silent = original;
    silent.c_lflag &= !libc::ECHO;
    silent.c_lflag |= libc::ECHONL;
    (&tty).write_all(prompt.as_bytes())?;
    // SAFETY: as above; `silent` is a valid termios derived from the current one.
    unsafe { libc::tcsetattr(fd, libc::TCSANOW, &silent) };
    let mut line = String::new();
    let read = std::io::BufReader::new(&tty).read_line(&mut line);
    // SAFETY: restores the settings read above.
    unsafe { libc::tcsetattr(fd, libc::TCSANOW, &original) };
    read.context("cannot read from the terminal")?;
    Ok(line.trim_end_matches(['\n', '\r']).to_owned())
}

/// The data directory unlocked with the site passphrase when it is encrypted.
pub fn unlock(data_dir: DataDir) -> anyhow::Result<DataDir> {
    if !data_dir.is_encrypted() {
        return Ok(data_dir);
    }
    let passphrase = secret(PASSPHRASE_ENV, "site passphrase: ", false)?;
    Ok(data_dir.unlock(&passphrase)?)
}

/// Unlocks and signs `user` in (default: the first administrator), for every command that
/// opens the store. A directory without any account must be initialised first.
pub fn sign_in(data_dir: DataDir, user: Option<&str>) -> anyhow::Result<DataDir> {
    let data_dir = unlock(data_dir)?;
    if !data_dir.database_path().is_file() {
        return Err(StoreError::NoDatabase {
            path: data_dir.database_path(),
        }
        .into());
    }
    let name = match user {
        Some(name) => name.to_owned(),
        None => Store::default_administrator(&data_dir)?.with_context(|| {
            format!(
                "{} has no account yet: create its administrator with `airway-booth db init --admin NAME`",
                data_dir.root().display()
            )
        })?,
    };
    let password = secret(PASSWORD_ENV, &format!("password for {name}: "), false)?;
    let store = Store::sign_in(&data_dir, &name, &password)?;
    Ok(store.data_dir().clone())
}

/// `db init`: a new directory is created encrypted (the passphrase is asked twice), an
/// existing one is unlocked; then signed in as `user` when it already has accounts.
pub fn prepare_init(data_dir: DataDir, user: Option<&str>) -> anyhow::Result<DataDir> {
    let data_dir = if data_dir.database_path().exists() {
        unlock(data_dir)?
    } else if data_dir.is_encrypted() {
        // An envelope without a database: a first start interrupted after writing the key.
        unlock(data_dir)?
    } else {
        let passphrase = secret(PASSPHRASE_ENV, "new site passphrase: ", true)?;
        data_dir.create_encrypted(&passphrase)?
    };
    let has_accounts =
        data_dir.database_path().exists() && Store::default_administrator(&data_dir)?.is_some();
    if has_accounts {
        sign_in(data_dir, user)
    } else {
        Ok(data_dir)
    }
}
