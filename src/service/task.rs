//! The task model of a job (Meilisearch's): `enqueued -> processing -> succeeded | failed |
//! canceled`, and back to `enqueued` when a shutdown or a crash interrupts `processing`. The same
//! lowercase strings are the `status` of the API, the `status` column of the store (checked by the
//! migration) and the label of the telemetry.

use serde::{Deserialize, Serialize};

/// The status of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase", type_name = "text")]
pub enum JobStatus {
    Enqueued,
    Processing,
    Succeeded,
    Failed,
    Canceled,
}

/// Who canceled a job: a client (`POST /v1/jobs/{id}/cancel`) or the graceful shutdown (the job
/// is then re-enqueued, not recorded as canceled).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, sqlx::Type)]
#[serde(rename_all = "lowercase")]
#[sqlx(rename_all = "lowercase", type_name = "text")]
pub enum CanceledBy {
    Api,
    Shutdown,
}

/// A `status` string that is none of [`JobStatus::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("status = {0:?}: expected one of {names:?}", names = JobStatus::NAMES)]
pub struct UnknownStatus(pub String);

impl JobStatus {
    /// Every status, in lifecycle order.
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Enqueued,
        JobStatus::Processing,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Canceled,
    ];

    /// The names of [`JobStatus::ALL`].
    pub const NAMES: [&'static str; 5] =
        ["enqueued", "processing", "succeeded", "failed", "canceled"];

    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Enqueued => "enqueued",
            JobStatus::Processing => "processing",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Canceled => "canceled",
        }
    }

    /// Succeeded, failed or canceled: the job will not change again.
    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Canceled
        )
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for JobStatus {
    type Err = UnknownStatus;
    fn from_str(s: &str) -> Result<JobStatus, UnknownStatus> {
        JobStatus::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| UnknownStatus(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_serde_and_parse_agree() {
        for (s, name) in JobStatus::ALL.into_iter().zip(JobStatus::NAMES) {
            assert_eq!(s.as_str(), name);
            assert_eq!(serde_json::to_value(s).unwrap(), name);
            assert_eq!(name.parse::<JobStatus>(), Ok(s));
        }
        let e = "done".parse::<JobStatus>().unwrap_err();
        assert_eq!(
            e.to_string(),
            r#"status = "done": expected one of ["enqueued", "processing", "succeeded", "failed", "canceled"]"#
        );
        assert!(!JobStatus::Processing.is_finished() && JobStatus::Canceled.is_finished());
        assert_eq!(serde_json::to_value(CanceledBy::Api).unwrap(), "api");
        assert_eq!(
            serde_json::to_value(CanceledBy::Shutdown).unwrap(),
            "shutdown"
        );
    }
}
