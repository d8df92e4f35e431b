//! `airway-booth users add|list|disable|reset-password`: the site's accounts (administrator).

use std::io::Write;

use anyhow::Context;

use crate::store::{DataDir, Role, Store};

#[derive(Debug, clap::Subcommand)]
pub enum UsersCommand {
    /// Create an account.
    Add {
        name: String,
        /// clinician, annotator, reviewer or administrator.
        #[arg(long)]
        role: String,
        /// The initial password [default: asked on the terminal].
        #[arg(long)]
        password: Option<String>,
    },
    /// List the accounts (never their passwords).
    List {
        #[arg(long)]
        json: bool,
    },
    /// Disable an account: it can no longer sign in.
    Disable { name: String },
    /// Set a new password (and enable the account again).
    ResetPassword {
        name: String,
        /// The new password [default: asked on the terminal].
        #[arg(long)]
        password: Option<String>,
    },
}

fn new_password(given: &Option<String>, name: &str) -> anyhow::Result<String> {
    match given {
        Some(password) => Ok(password.clone()),
        None => super::access::secret(
            "AIRWAY_BOOTH_NEW_PASSWORD",
            &format!("new password for {name}: "),
            true,
        ),
    }
}

/// The signed-in account the CLI acts as.
fn actor(store: &Store) -> anyhow::Result<String> {
    store
        .session()
        .account_name()
        .map(str::to_owned)
        .context("accounts are managed by a signed-in administrator (db init --admin NAME first)")
}

pub fn run(command: &UsersCommand, data_dir: &DataDir, out: &mut dyn Write) -> anyhow::Result<()> {
    let mut store = Store::open_existing(data_dir)?;
    match command {
        UsersCommand::Add {
            name,
            role,
            password,
        } => {
            let role = Role::parse(role).with_context(|| {
                format!("unknown role {role:?}: clinician, annotator, reviewer or administrator")
            })?;
            let actor = actor(&store)?;
            store.authorize(crate::store::Action::ManageAccounts)?;
            let password = new_password(password, name)?;
            store.create_account(&actor, name, role, &password)?;
            writeln!(out, "account {name} created with role {role}")?;
        }
        UsersCommand::List { json } => {
            let accounts = store.accounts()?;
            if *json {
                writeln!(out, "{}", serde_json::to_string_pretty(&accounts)?)?;
            } else {
                writeln!(
                    out,
                    "{:<24}  {:<13}  {:<8}  created",
                    "name", "role", "state"
                )?;
                for account in &accounts {
                    writeln!(
                        out,
                        "{:<24}  {:<13}  {:<8}  {} by {}",
                        account.name,
                        account.role,
                        if account.disabled {
                            "disabled"
                        } else {
                            "active"
                        },
                        account.created_at,
                        account.created_by
                    )?;
                }
            }
        }
        UsersCommand::Disable { name } => {
            let actor = actor(&store)?;
            store.write(&actor, |w| w.disable_account(name))?;
            writeln!(out, "account {name} disabled")?;
        }
        UsersCommand::ResetPassword { name, password } => {
            let actor = actor(&store)?;
            store.authorize(crate::store::Action::ManageAccounts)?;
            let password = new_password(password, name)?;
            store.write(&actor, |w| w.reset_password(name, &password))?;
            writeln!(out, "password of {name} reset")?;
        }
    }
    Ok(())
}
