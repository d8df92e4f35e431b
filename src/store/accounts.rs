//! Local accounts and sign-in.
//!
//! Passwords are hashed with Argon2id (RFC 9106) through the RustCrypto `argon2` crate, which
//! draws a fresh 16-byte salt for every hash and stores the parameters in the PHC string, so
//! a later increase of the cost applies to new passwords without invalidating old ones. No
//! password, and no hash, ever reaches the audit log or a message.
//!
//! Sign-in is rate-limited per account name: after [`MAX_FAILURES`] failures in a row, every
//! attempt in the following [`LOCKOUT_MINUTES`] minutes is refused without looking at the
//! password (and is itself logged as a failure). The counts come from the audit log, so the
//! limit holds across restarts and across the GUI and the CLI. Unknown names and wrong
//! passwords give the same message, and an unknown name still costs one Argon2id
//! verification, so neither the message nor the time reveals which accounts exist.

use std::sync::OnceLock;

use argon2::{Argon2, PasswordHasher, PasswordVerifier};
use rusqlite::{params, Connection, TransactionBehavior};
use serde::Serialize;

use super::audit::{self, AuditAction};
use super::ids::RowId;
use super::roles::{Action, Role, SignedIn};
use super::{now_text, sql, Store, StoreError, Writer};

/// Consecutive failed sign-ins after which an account name is locked out.
pub const MAX_FAILURES: usize = 5;
/// How long the lock-out lasts after the last failure.
pub const LOCKOUT_MINUTES: i64 = 15;
/// Shortest password accepted.
pub const MIN_PASSWORD_CHARS: usize = 8;

/// One line of `users list`: never the hash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AccountSummary {
    pub id: RowId,
    pub name: String,
    pub role: Role,
    pub disabled: bool,
    pub created_at: String,
    pub created_by: String,
}

/// Account names: 1–64 characters of a–z, 0–9, `.`, `_`, `-` (they appear in every audit
/// row and on the command line, so no spaces and no case ambiguity).
pub fn check_name(name: &str) -> Result<(), StoreError> {
    let valid = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| {
            b.is_ascii_lowercase() || b.is_ascii_digit() || matches!(b, b'.' | b'_' | b'-')
        });
    if valid {
        Ok(())
    } else {
        Err(StoreError::Invalid {
            field: "account name".into(),
            reason: format!(
                "{:?} must be 1–64 characters of a–z, 0–9, '.', '_' and '-'",
                name.chars().take(80).collect::<String>()
            ),
        })
    }
}

fn check_password(password: &str) -> Result<(), StoreError> {
    if password.chars().count() < MIN_PASSWORD_CHARS {
        return Err(StoreError::Invalid {
            field: "password".into(),
            reason: format!("must have at least {MIN_PASSWORD_CHARS} characters"),
        });
    }
    Ok(())
}

/// The Argon2id PHC string of `password` (default parameters of the crate: m = 19 MiB,
/// t = 2, p = 1, RFC 9106's minimum recommendation for interactive use).
fn hash_password(password: &str) -> Result<String, StoreError> {
    let hash: argon2::PasswordHash = Argon2::default()
        .hash_password(password.as_bytes())
        .map_err(|error| StoreError::Invalid {
            field: "password".into(),
            reason: format!("cannot be hashed: {error}"),
        })?;
    Ok(hash.to_string())
}

fn password_matches(password: &str, phc: &str) -> bool {
    match argon2::PasswordHash::new(phc) {
        Ok(hash) => Argon2::default()
            .verify_password(password.as_bytes(), &hash)
            .is_ok(),
        Err(_) => false,
    }
}

/// A hash to verify against when the name is unknown, so that case costs the same time.
fn decoy_hash() -> &'static str {
    static DECOY: OnceLock<String> = OnceLock::new();
    DECOY.get_or_init(|| hash_password("decoy password of no account").unwrap_or_default())
}

/// Whether any account exists (an unclaimed store has none; neither has a database at a
/// schema version before accounts, which only tests of the upgrade path open).
pub(crate) fn any_account(conn: &Connection, path: &std::path::Path) -> Result<bool, StoreError> {
    let read = |source| StoreError::sqlite(path, "look up accounts", source);
    let has_table: bool = conn
        .query_row(
            "SELECT EXISTS (SELECT 1 FROM sqlite_schema WHERE type = 'table' AND name = 'accounts')",
            [],
            |row| row.get(0),
        )
        .map_err(read)?;
    if !has_table {
        return Ok(false);
    }
    conn.query_row("SELECT EXISTS (SELECT 1 FROM accounts)", [], |row| {
        row.get(0)
    })
    .map_err(read)
}

struct StoredAccount {
    id: RowId,
    role: Role,
    password_hash: String,
    disabled: bool,
}

fn find_account(conn: &Connection, name: &str) -> rusqlite::Result<Option<StoredAccount>> {
    sql::optional(conn.query_row(
        "SELECT id, role, password_hash, disabled FROM accounts WHERE name = ?1",
        params![name],
        |row| {
            let role: String = row.get(1)?;
            let role = Role::parse(&role).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    1,
                    rusqlite::types::Type::Text,
                    format!("unknown role {role:?} in accounts.role").into(),
                )
            })?;
            Ok(StoredAccount {
                id: row.get(0)?,
                role,
                password_hash: row.get(2)?,
                disabled: row.get(3)?,
            })
        },
    ))
}

/// Verifies `name` and `password` and logs the attempt, in one immediate transaction (so
/// two attempts at once are counted one after the other). See the module documentation.
pub(crate) fn sign_in(
    conn: &mut Connection,
    path: &std::path::Path,
    name: &str,
    password: &str,
) -> Result<SignedIn, StoreError> {
    let sqlite = |context: &'static str| move |source| StoreError::sqlite(path, context, source);
    // The name as logged: trimmed and bounded, never empty (the audit log requires an actor).
    let logged: String = match name.trim() {
        "" => "(no name)".to_owned(),
        trimmed => trimmed.chars().take(64).collect(),
    };
    let tx = conn
        .transaction_with_behavior(TransactionBehavior::Immediate)
        .map_err(sqlite("begin sign-in"))?;
    let now = chrono::Utc::now();
    let now_text = now_text();
    let fail = |tx: &Connection, reason: &str| {
        audit::insert_entry(
            tx,
            &now_text,
            &logged,
            "accounts",
            &logged,
            AuditAction::SignInFailed,
            None,
            Some(serde_json::json!({ "reason": reason }).to_string()),
        )
        .map_err(sqlite("log failed sign-in"))
    };
    if let Some(until) = locked_until(&tx, &logged, now).map_err(sqlite("read sign-in history"))? {
        fail(&tx, "rate limited")?;
        tx.commit().map_err(sqlite("commit sign-in"))?;
        return Err(StoreError::RateLimited {
            name: logged,
            until: until.to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
        });
    }
    let account = find_account(&tx, name.trim()).map_err(sqlite("read account"))?;
    let verified = match &account {
        Some(account) => password_matches(password, &account.password_hash),
        None => {
            let _ = password_matches(password, decoy_hash());
            false
        }
    };
    let account = match account {
        Some(account) if verified => account,
        other => {
            fail(
                &tx,
                if other.is_some() {
                    "wrong password"
                } else {
                    "unknown account"
                },
            )?;
            tx.commit().map_err(sqlite("commit sign-in"))?;
            return Err(StoreError::SignInFailed { name: logged });
        }
    };
    if account.disabled {
        fail(&tx, "account disabled")?;
        tx.commit().map_err(sqlite("commit sign-in"))?;
        return Err(StoreError::AccountDisabled { name: logged });
    }
    audit::insert_entry(
        &tx,
        &now_text,
        &logged,
        "accounts",
        &logged,
        AuditAction::SignIn,
        None,
        None,
    )
    .map_err(sqlite("log sign-in"))?;
    tx.commit().map_err(sqlite("commit sign-in"))?;
    Ok(SignedIn {
        account_id: account.id,
        name: logged,
        role: account.role,
    })
}

/// The end of the lock-out of `name`, if its last [`MAX_FAILURES`] sign-in events are all
/// failures and the latest is less than [`LOCKOUT_MINUTES`] old.
fn locked_until(
    conn: &Connection,
    name: &str,
    now: chrono::DateTime<chrono::Utc>,
) -> rusqlite::Result<Option<chrono::DateTime<chrono::Utc>>> {
    let mut statement = conn.prepare(
        "SELECT action, at FROM audit_log
         WHERE table_name = 'accounts' AND row_id = ?1 AND action IN ('sign_in', 'sign_in_failed')
         ORDER BY seq DESC LIMIT ?2",
    )?;
    let events = statement
        .query_map(params![name, MAX_FAILURES as i64], |row| {
            Ok((row.get::<_, String>(0)?, row.get::<_, String>(1)?))
        })?
        .collect::<rusqlite::Result<Vec<_>>>()?;
    if events.len() < MAX_FAILURES || events.iter().any(|(action, _)| action != "sign_in_failed") {
        return Ok(None);
    }
    let latest = chrono::DateTime::parse_from_rfc3339(&events[0].1)
        .map(|at| at.with_timezone(&chrono::Utc))
        .map_err(|error| {
            rusqlite::Error::FromSqlConversionFailure(
                1,
                rusqlite::types::Type::Text,
                Box::new(error),
            )
        })?;
    let until = latest + chrono::Duration::minutes(LOCKOUT_MINUTES);
    Ok((now < until).then_some(until))
}

impl Writer<'_> {
    /// Creates an account with `role` and `password`.
    pub fn create_account(
        &mut self,
        name: &str,
        role: Role,
        password: &str,
    ) -> Result<RowId, StoreError> {
        self.authorize(Action::ManageAccounts)?;
        check_name(name)?;
        check_password(password)?;
        if find_account(&self.tx, name)
            .map_err(self.sqlite_error("read account"))?
            .is_some()
        {
            return Err(StoreError::Invalid {
                field: "account name".into(),
                reason: format!("{name} already exists"),
            });
        }
        let id = RowId::new();
        self.tx
            .execute(
                "INSERT INTO accounts (id, name, role, password_hash, disabled, created_at, created_by)
                 VALUES (?1, ?2, ?3, ?4, 0, ?5, ?6)",
                params![id, name, role.as_str(), hash_password(password)?, self.now, self.actor],
            )
            .map_err(self.sqlite_error("insert account"))?;
        self.audit_insert(
            "accounts",
            &id.to_string(),
            &serde_json::json!({ "name": name, "role": role }),
        )?;
        Ok(id)
    }

    /// Disables an account: it can no longer sign in; its name stays in the audit log.
    pub fn disable_account(&mut self, name: &str) -> Result<(), StoreError> {
        self.authorize(Action::ManageAccounts)?;
        let account = self.require_account(name)?;
        if self.actor == name {
            return Err(StoreError::Invalid {
                field: "account".into(),
                reason: "an administrator cannot disable the account signed in".into(),
            });
        }
        if !account.disabled {
            self.tx
                .execute(
                    "UPDATE accounts SET disabled = 1 WHERE id = ?1",
                    params![account.id],
                )
                .map_err(self.sqlite_error("disable account"))?;
            self.audit_update(
                "accounts",
                &account.id.to_string(),
                &serde_json::json!({ "disabled": false }),
                &serde_json::json!({ "disabled": true }),
            )?;
        }
        Ok(())
    }

    /// Sets a new password and enables the account again.
    pub fn reset_password(&mut self, name: &str, password: &str) -> Result<(), StoreError> {
        self.authorize(Action::ManageAccounts)?;
        check_password(password)?;
        let account = self.require_account(name)?;
        self.tx
            .execute(
                "UPDATE accounts SET password_hash = ?2, disabled = 0 WHERE id = ?1",
                params![account.id, hash_password(password)?],
            )
            .map_err(self.sqlite_error("reset password"))?;
        let mut fields = vec!["password_hash"];
        if account.disabled {
            fields.push("disabled");
        }
        self.audit_fields(
            "accounts",
            &account.id.to_string(),
            AuditAction::Update,
            &fields,
        )
    }

    fn require_account(&self, name: &str) -> Result<StoredAccount, StoreError> {
        find_account(&self.tx, name)
            .map_err(self.sqlite_error("read account"))?
            .ok_or_else(|| StoreError::NotFound {
                entity: "account",
                id: name.to_owned(),
            })
    }
}

impl Store {
    /// The first start of a data directory: creates its administrator. Refused once any
    /// account exists (later accounts are created by a signed-in administrator).
    pub fn create_first_administrator(
        &mut self,
        name: &str,
        password: &str,
    ) -> Result<RowId, StoreError> {
        if any_account(&self.conn, &self.path)? {
            return Err(StoreError::Invalid {
                field: "administrator".into(),
                reason: format!("{} already has accounts", self.path.display()),
            });
        }
        check_name(name)?;
        self.write(name, |writer| {
            writer.create_account(name, Role::Administrator, password)
        })
    }

    /// Every account, by name.
    pub fn accounts(&self) -> Result<Vec<AccountSummary>, StoreError> {
        self.authorize(Action::ManageAccounts)?;
        let read = |source| StoreError::sqlite(&self.path, "list accounts", source);
        let mut statement = self
            .conn
            .prepare("SELECT id, name, role, disabled, created_at, created_by FROM accounts ORDER BY name")
            .map_err(read)?;
        let rows = statement
            .query_map([], |row| {
                let role: String = row.get(2)?;
                Ok(AccountSummary {
                    id: row.get(0)?,
                    name: row.get(1)?,
                    role: Role::parse(&role).ok_or_else(|| {
                        rusqlite::Error::FromSqlConversionFailure(
                            2,
                            rusqlite::types::Type::Text,
                            format!("unknown role {role:?} in accounts.role").into(),
                        )
                    })?,
                    disabled: row.get(3)?,
                    created_at: row.get(4)?,
                    created_by: row.get(5)?,
                })
            })
            .map_err(read)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(read)
    }

    /// The name of the oldest enabled administrator (the CLI's default `--user`).
    pub fn default_administrator(data_dir: &super::DataDir) -> Result<Option<String>, StoreError> {
        let store = Self::open_with(data_dir, super::schema::MIGRATIONS)?;
        sql::optional(store.conn.query_row(
            "SELECT name FROM accounts WHERE role = 'administrator' AND disabled = 0 ORDER BY rowid LIMIT 1",
            [],
            |row| row.get(0),
        ))
        .map_err(|source| StoreError::sqlite(&store.path, "find the administrator", source))
    }

    /// Checks the signed-in account's password again (unlocking a locked screen), with the
    /// same rate limit and audit as a sign-in.
    pub fn confirm_password(&mut self, password: &str) -> Result<(), StoreError> {
        let super::Session::Account(signed_in) = &self.session else {
            return Ok(());
        };
        let name = signed_in.name.clone();
        sign_in(&mut self.conn, &self.path, &name, password).map(|_| ())
    }

    /// Creates an account (administrator only).
    pub fn create_account(
        &mut self,
        actor: &str,
        name: &str,
        role: Role,
        password: &str,
    ) -> Result<RowId, StoreError> {
        self.write(actor, |writer| writer.create_account(name, role, password))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_password_hash_is_argon2id_salted_and_verifies_only_its_password() {
        let first = hash_password("correct horse").unwrap();
        let second = hash_password("correct horse").unwrap();
        assert!(first.starts_with("$argon2id$v=19$"), "{first}");
        assert_ne!(first, second, "a fresh salt per hash");
        assert!(!first.contains("correct horse"));
        assert!(password_matches("correct horse", &first));
        assert!(!password_matches("correct horsf", &first));
        assert!(!password_matches("correct horse", "not a phc string"));
    }

    #[test]
    fn names_are_lowercase_identifiers() {
        for good in ["admin", "dr.smith", "nurse_2", "a-b"] {
            assert!(check_name(good).is_ok(), "{good}");
        }
        for bad in ["", "Admin", "dr smith", "x'; drop", &"a".repeat(65)] {
            assert!(check_name(bad).is_err(), "{bad}");
        }
    }
}
