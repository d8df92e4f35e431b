//! `airway-booth db init|check|backup FILE|migrate`: maintenance of the data directory.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};

use crate::store::check::{check, remove_orphans};
use crate::store::{DataDir, Store};

#[derive(Debug, clap::Subcommand)]
pub enum DbCommand {
    /// Create the data directory and its database (an existing one is brought up to date).
    /// A new directory is encrypted with the site passphrase; with no account yet, creates
    /// the administrator NAME (password from the terminal or AIRWAY_BOOTH_PASSWORD).
    Init {
        /// Name of the administrator to create on first start.
        #[arg(long, value_name = "NAME")]
        admin: Option<String>,
    },
    /// Change the site passphrase (administrator): the data key is rewrapped, no data is
    /// re-encrypted. The new one comes from the terminal or AIRWAY_BOOTH_NEW_PASSPHRASE.
    Passphrase,
    /// Verify the database (integrity_check, foreign_key_check) and every media file; exits
    /// non-zero when anything is wrong.
    Check {
        /// Delete orphaned and temporary media files (left by interrupted writes) first.
        #[arg(long)]
        remove_orphans: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Copy the live database to FILE with SQLite's online backup API (safe while the
    /// application is running; copy `media/` separately, its files never change).
    Backup {
        /// Destination file; must not exist yet.
        file: PathBuf,
    },
    /// Apply pending schema migrations and report the schema version.
    Migrate {
        /// Also convert a plain data directory to an encrypted one in place (verified backup
        /// first; the new site passphrase from the terminal or AIRWAY_BOOTH_PASSPHRASE).
        #[arg(long)]
        encrypt: bool,
    },
}

/// Runs a `db` subcommand on the data directory, printing to `out`.
pub fn run(command: &DbCommand, data_dir: &DataDir, out: &mut dyn Write) -> anyhow::Result<()> {
    match command {
        DbCommand::Init { admin } => {
            let mut store = Store::open(data_dir)
                .with_context(|| format!("cannot initialise {}", data_dir.root().display()))?;
            if let Some(admin) = admin {
                if store.session().account_name().is_none() {
                    let password = super::access::secret(
                        super::access::PASSWORD_ENV,
                        &format!("password for the new administrator {admin}: "),
                        true,
                    )?;
                    store.create_first_administrator(admin, &password)?;
                    writeln!(out, "administrator {admin} created")?;
                }
            }
            writeln!(
                out,
                "database {} ready at schema version {} ({})",
                store.database_path().display(),
                store.schema_version()?,
                if store.is_encrypted() {
                    "encrypted: SQLCipher database, sealed media"
                } else {
                    "NOT encrypted: convert with db migrate --encrypt"
                }
            )?;
        }
        DbCommand::Passphrase => {
            let store = Store::open_existing(data_dir)?;
            store.authorize(crate::store::Action::ChangePassphrase)?;
            if !store.is_encrypted() {
                bail!("{} is not encrypted", data_dir.root().display());
            }
            let old = super::access::secret(
                super::access::PASSPHRASE_ENV,
                "current site passphrase: ",
                false,
            )?;
            let new = super::access::secret(
                super::access::NEW_PASSPHRASE_ENV,
                "new site passphrase: ",
                true,
            )?;
            store.change_passphrase(&old, &new)?;
            writeln!(
                out,
                "site passphrase changed; the data key was rewrapped, no data re-encrypted"
            )?;
        }
        DbCommand::Migrate { encrypt: true } => {
            let store = Store::open_existing(data_dir)?;
            store.authorize(crate::store::Action::ChangePassphrase)?;
            let passphrase = super::access::secret(
                super::access::PASSPHRASE_ENV,
                "new site passphrase: ",
                true,
            )?;
            let (_, report) = crate::store::encrypt::encrypt_in_place(store, &passphrase)?;
            writeln!(
                out,
                "encrypted {}: {} tables, {} rows, {} media files verified; the plain copies \
                 {} and {} hold identifying data: delete them once db check is clean",
                data_dir.root().display(),
                report.tables,
                report.rows,
                report.media_files,
                report.database_backup.display(),
                report.media_backup.display()
            )?;
        }
        DbCommand::Migrate { encrypt: false } => {
            let store = Store::open_existing(data_dir)?;
            let report = store.migration_report();
            if report.applied.is_empty() {
                writeln!(
                    out,
                    "schema version {} is current; nothing to migrate",
                    report.to_version
                )?;
            } else {
                writeln!(
                    out,
                    "migrated {} from schema version {} to {} ({})",
                    store.database_path().display(),
                    report.from_version,
                    report.to_version,
                    report.applied.join(", ")
                )?;
            }
        }
        DbCommand::Check {
            remove_orphans: remove,
            json,
        } => {
            let mut store = Store::open_existing(data_dir)?;
            if *remove {
                for path in remove_orphans(&mut store)? {
                    writeln!(out, "removed {}", path.display())?;
                }
            }
            let report = check(&store)?;
            if *json {
                writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
            } else {
                writeln!(out, "{report}")?;
            }
            if !report.is_ok() {
                bail!("db check found problems in {}", data_dir.root().display());
            }
        }
        DbCommand::Backup { file } => {
            let store = Store::open_existing(data_dir)?;
            let report = store.backup_to(file)?;
            writeln!(
                out,
                "backed up {} to {} (schema version {}, {} pages, {} bytes, integrity ok)",
                store.database_path().display(),
                report.path.display(),
                report.schema_version,
                report.pages,
                report.bytes
            )?;
        }
    }
    Ok(())
}

/// `airway-booth bench store`: durability costs measured on this machine's disk.
#[derive(Debug, clap::Args)]
pub struct StoreBenchArgs {
    /// Capture transactions to time (each: one patient visit's worth of frames).
    #[arg(long, default_value_t = 100)]
    pub transactions: u32,
    /// Frames per transaction (one media file and one capture row each).
    #[arg(long, default_value_t = 4)]
    pub frames: u32,
    /// Bytes per frame (a 1280×720 JPEG is about 150 kB).
    #[arg(long, default_value_t = 150_000)]
    pub frame_bytes: usize,
}

/// Times, in scratch data directories under the system temp dir (removed afterwards), first
/// a plain then an encrypted store (SQLCipher database, sealed media): transactions of
/// `frames` captures with their media files (each file and each commit fsynced,
/// synchronous=FULL), an online backup, and `db check`. Prints the figures and the
/// encrypted/plain throughput ratio of this run.
pub fn run_bench(args: &StoreBenchArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    writeln!(out, "-- plain store")?;
    let plain = bench_one(args, false, out)?;
    writeln!(
        out,
        "-- encrypted store (SQLCipher + XChaCha20-Poly1305 media)"
    )?;
    let encrypted = bench_one(args, true, out)?;
    writeln!(
        out,
        "encrypted / plain capture-transaction throughput: {:.2} ({encrypted:.1} vs {plain:.1} transactions/s, same run)",
        encrypted / plain
    )?;
    Ok(())
}

/// One run of [`run_bench`]; returns transactions per second.
fn bench_one(args: &StoreBenchArgs, encrypted: bool, out: &mut dyn Write) -> anyhow::Result<f64> {
    use crate::domain::{Consent, Consultation, Identity, Patient};
    use crate::store::captures::NewCapture;
    use rand::RngCore;
    use std::time::Instant;

    anyhow::ensure!(
        args.transactions > 0 && args.frames > 0 && args.frame_bytes > 0,
        "all bench sizes must be positive"
    );
    let scratch = std::env::temp_dir().join(format!(
        "airway-booth-bench-{}-{}",
        std::process::id(),
        if encrypted { "encrypted" } else { "plain" }
    ));
    let result = (|| -> anyhow::Result<f64> {
        let data_dir = if encrypted {
            DataDir::at(&scratch).create_encrypted("bench passphrase")?
        } else {
            DataDir::at(&scratch)
        };
        let mut store = Store::open(&data_dir)?;
        let mut rng = rand::rng();
        let mut latencies = Vec::with_capacity(args.transactions as usize);
        let started = Instant::now();
        for transaction in 0..args.transactions {
            let mut frames = vec![vec![0u8; args.frame_bytes]; args.frames as usize];
            frames.iter_mut().for_each(|frame| rng.fill_bytes(frame));
            let begun = Instant::now();
            store.write("bench", |w| {
                let study_id = w.new_study_id()?;
                let patient = Patient {
                    study_id,
                    identity: Identity {
                        full_name: format!("Bench {transaction}"),
                        date_of_birth: None,
                        hospital_record_number: None,
                    },
                    sex: None,
                    consent: Consent::not_given(),
                };
                let patient_id = w.create_patient(&patient)?;
                let visit = Consultation {
                    visit_date: chrono::Utc::now().date_naive(),
                    operator: "bench".into(),
                    stated_age_years: None,
                    dentures: None,
                    beard: None,
                    assessment: Default::default(),
                };
                let consultation_id = w.add_consultation(patient_id, &visit)?;
                for (index, frame) in frames.iter().enumerate() {
                    let media = w.put_media(frame, "application/octet-stream", None)?;
                    w.add_capture(&NewCapture {
                        consultation_id,
                        protocol_step: "bench".into(),
                        stream_role: "frontal".into(),
                        media,
                        frame_time_us: index as u64 * 33_333,
                        quality: serde_json::Map::new(),
                        step_outcome_id: None,
                        source: crate::domain::CaptureSource::Synthetic {
                            description: "db bench: random bytes".into(),
                        },
                    })?;
                }
                Ok(())
            })?;
            latencies.push(begun.elapsed().as_secs_f64() * 1e3);
        }
        let total = started.elapsed().as_secs_f64();
        latencies.sort_by(f64::total_cmp);
        let percentile = |p: f64| latencies[((latencies.len() - 1) as f64 * p).round() as usize];
        let megabytes =
            f64::from(args.transactions) * f64::from(args.frames) * args.frame_bytes as f64 / 1e6;
        writeln!(
            out,
            "store bench: {} transactions of {} frames × {} B: {:.1} transactions/s, {:.1} frames/s, {:.1} MB/s; \
             latency median {:.1} ms, p95 {:.1} ms, max {:.1} ms",
            args.transactions,
            args.frames,
            args.frame_bytes,
            f64::from(args.transactions) / total,
            f64::from(args.transactions * args.frames) / total,
            megabytes / total,
            percentile(0.5),
            percentile(0.95),
            percentile(1.0)
        )?;
        let backup_path = scratch.join("bench-backup.sqlite");
        let begun = Instant::now();
        let backup = store.backup_to(&backup_path)?;
        writeln!(
            out,
            "online backup: {} bytes in {:.1} ms",
            backup.bytes,
            begun.elapsed().as_secs_f64() * 1e3
        )?;
        let begun = Instant::now();
        let report = check(&store)?;
        anyhow::ensure!(
            report.is_ok(),
            "the bench store failed its own check:\n{report}"
        );
        writeln!(
            out,
            "db check: {} media files ({megabytes:.1} MB) verified in {:.1} ms",
            report.media_rows,
            begun.elapsed().as_secs_f64() * 1e3
        )?;
        Ok(f64::from(args.transactions) / total)
    })();
    let cleanup = std::fs::remove_dir_all(&scratch);
    let throughput = result?;
    cleanup.with_context(|| format!("cannot remove the bench directory {}", scratch.display()))?;
    Ok(throughput)
}
