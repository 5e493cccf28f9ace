//! The HTTP matching service (axum + tokio, job queue on rayon, SQLite store). (Issue 6.)
