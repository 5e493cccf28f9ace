//! Scratch PostgreSQL databases for tests: one fresh database per test, so tests that need
//! PostgreSQL run in parallel. The server is named by `FLOWMATCH_TEST_DATABASE_URL` (e.g.
//! `postgres://postgres@127.0.0.1:5432/test`, the database used to issue `CREATE DATABASE`);
//! without it [`TestDb::create`] returns `None` and prints that the test was skipped.
//!
//! Everything here is blocking (each call runs on its own thread and runtime), so it serves
//! synchronous integration tests and async unit tests alike.

use sqlx::Connection;
use sqlx::postgres::PgConnection;

/// The variable naming the test server.
pub const ENV: &str = "FLOWMATCH_TEST_DATABASE_URL";

/// A database created for one test, dropped (with its connections) when this is dropped.
#[derive(Debug)]
pub struct TestDb {
    /// URL of the scratch database.
    pub url: String,
    name: String,
    admin_url: String,
}

/// `url` with its database (path) replaced by `name`, keeping the query string.
pub fn with_database(url: &str, name: &str) -> String {
    let (scheme, rest) = url.split_once("://").unwrap_or(("postgres", url));
    let (authority, path) = rest.split_once('/').unwrap_or((rest, ""));
    match path.split_once('?') {
        Some((_, q)) => format!("{scheme}://{authority}/{name}?{q}"),
        None => format!("{scheme}://{authority}/{name}"),
    }
}

/// Run `f` on a fresh current-thread runtime on its own thread (callable from async code).
fn blocking<T: Send + 'static>(
    f: impl std::future::Future<Output = T> + Send + 'static,
) -> std::io::Result<T> {
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map(|rt| rt.block_on(f))
    })
    .join()
    .map_err(|_| std::io::Error::other("the database thread panicked"))?
}

impl TestDb {
    /// A fresh empty database named after `test`, or `None` (with a message on stderr) when
    /// [`ENV`] is unset. Panics when the variable is set but the server refuses: a test run that
    /// asked for PostgreSQL must not pass without it.
    pub fn create(test: &str) -> Option<TestDb> {
        let Ok(admin_url) = std::env::var(ENV) else {
            eprintln!("{test}: PostgreSQL part skipped ({ENV} is not set)");
            return None;
        };
        let tag: String = test
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() {
                    c.to_ascii_lowercase()
                } else {
                    '_'
                }
            })
            .take(40)
            .collect();
        let name = format!(
            "fmt_{tag}_{}",
            &uuid::Uuid::new_v4().simple().to_string()[..8]
        );
        let (admin, n) = (admin_url.clone(), name.clone());
        let created = blocking(async move {
            let mut c = PgConnection::connect(&admin).await?;
            sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{n}\"")))
                .execute(&mut c)
                .await?;
            c.close().await
        });
        match created {
            Ok(Ok(())) => {}
            Ok(Err(e)) => panic!("{ENV}={admin_url}: cannot create database {name}: {e}"),
            Err(e) => panic!("{ENV}={admin_url}: {e}"),
        }
        Some(TestDb {
            url: with_database(&admin_url, &name),
            name,
            admin_url,
        })
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        let (admin, n) = (self.admin_url.clone(), self.name.clone());
        let dropped = blocking(async move {
            let mut c = PgConnection::connect(&admin).await?;
            sqlx::raw_sql(sqlx::AssertSqlSafe(format!(
                "DROP DATABASE IF EXISTS \"{n}\" WITH (FORCE)"
            )))
            .execute(&mut c)
            .await?;
            c.close().await
        });
        if !matches!(dropped, Ok(Ok(()))) {
            eprintln!("warning: scratch database {} was not dropped", self.name);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn database_is_replaced_and_the_query_kept() {
        assert_eq!(
            with_database("postgres://postgres@127.0.0.1:5432/test", "x"),
            "postgres://postgres@127.0.0.1:5432/x"
        );
        assert_eq!(
            with_database("postgresql://u:p@h/db?sslmode=disable", "y"),
            "postgresql://u:p@h/y?sslmode=disable"
        );
        assert_eq!(
            with_database("postgres://h:5432", "z"),
            "postgres://h:5432/z"
        );
    }
}
