//! `flowmatch keys create --name N [--admin]`, `keys list`, `keys revoke ID`: the API keys of
//! `serve --auth required` (`crate::service::auth`), in the service's database (the same
//! `--data-dir` / `--database-url` as `serve`). A key is printed once, by `create`, alone on
//! stdout; the database keeps its hash.

use super::CliResult;
use crate::service::auth::{hash_key, new_key};
use crate::service::store::{ApiKeyRow, Store};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Data directory of the service (its SQLite file by default).
    #[arg(
        long,
        env = "FLOWMATCH_DATA_DIR",
        default_value = "flowmatch-data",
        global = true
    )]
    pub data_dir: PathBuf,
    /// Database URL of the service (default: `sqlite://<data-dir>/flowmatch.db`).
    #[arg(long, env = "FLOWMATCH_DATABASE_URL", global = true)]
    pub database_url: Option<String>,
    #[command(subcommand)]
    pub command: KeysCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum KeysCommand {
    /// Make a key; prints it (once) on stdout, its id and name on stderr.
    Create {
        /// A name for the key's holder (shown by `keys list`).
        #[arg(long)]
        name: String,
        /// The key sees and manages every owner's meshes, jobs and models.
        #[arg(long)]
        admin: bool,
    },
    /// Every key: id, name, role, creation time, revocation time.
    List,
    /// Revoke a key (by id): its requests get 401 from then on; its rows stay.
    Revoke {
        /// The key's id (from `keys create` or `keys list`).
        id: String,
    },
}

fn line(k: &ApiKeyRow) -> String {
    format!(
        "{}\t{}\t{}\tcreated {}\t{}",
        k.id,
        k.name,
        if k.admin { "admin" } else { "user" },
        k.created_at,
        match &k.revoked_at {
            Some(t) => format!("revoked {t}"),
            None => "active".to_string(),
        }
    )
}

pub fn run(args: Args) -> CliResult {
    let url = args
        .database_url
        .clone()
        .unwrap_or_else(|| format!("sqlite://{}", args.data_dir.join("flowmatch.db").display()));
    if crate::service::store::Backend::of_url(&url) == crate::service::store::Backend::Sqlite {
        std::fs::create_dir_all(&args.data_dir)
            .map_err(|e| format!("{}: {e}", args.data_dir.display()))?;
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let store = Store::open(&url)
            .await
            .map_err(|e| format!("database {url}: {e}"))?;
        let out: CliResult = match args.command {
            KeysCommand::Create { name, admin } => {
                if name.trim().is_empty() {
                    return Err("--name must not be empty".into());
                }
                let key = new_key().map_err(|e| format!("no random bytes: {e}"))?;
                let row = store
                    .insert_key(
                        &uuid::Uuid::new_v4().to_string(),
                        &name,
                        &hash_key(&key),
                        admin,
                    )
                    .await?;
                eprintln!(
                    "created {} key {} ({}); it is shown once, keep it now",
                    if admin { "admin" } else { "user" },
                    row.id,
                    row.name
                );
                println!("{key}");
                Ok(())
            }
            KeysCommand::List => {
                for k in store.list_keys().await? {
                    println!("{}", line(&k));
                }
                Ok(())
            }
            KeysCommand::Revoke { id } => {
                if store.revoke_key(&id).await? {
                    eprintln!("revoked key {id}");
                    Ok(())
                } else {
                    Err(format!("no active key with id {id:?}").into())
                }
            }
        };
        store.close().await;
        out
    })
}
