//! Cooperative cancellation: one token type polled by every long computation, and one
//! [`Canceled`] error that module errors wrap (`#[from]`).
//!
//! A [`CancelToken`] is cheap to clone; clones share one flag. The owner of a job keeps a clone
//! and calls [`CancelToken::cancel`]; the computation polls [`CancelToken::check`] at its natural
//! block boundaries (a Lanczos block, a subspace iteration, a batch of traced points) and returns
//! `Err(Canceled)` (wrapped in its module error) at the next one.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The computation was stopped by its [`CancelToken`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("canceled")]
pub struct Canceled;

/// A shared cancel flag. `Default` is a fresh, uncanceled token.
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    /// A fresh token; cancel it through any clone.
    pub fn new() -> Self {
        Self::default()
    }

    /// A token for callers that never cancel (nobody else holds a clone of it).
    pub fn never() -> Self {
        Self::default()
    }

    /// Raise the flag: every holder's next [`check`](Self::check) fails.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether the flag has been raised.
    pub fn is_canceled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// `Err(Canceled)` once the flag has been raised.
    pub fn check(&self) -> Result<(), Canceled> {
        if self.is_canceled() {
            Err(Canceled)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_flag() {
        let t = CancelToken::new();
        let held = t.clone();
        assert_eq!(t.check(), Ok(()));
        held.cancel();
        assert!(t.is_canceled());
        assert_eq!(t.check(), Err(Canceled));
        assert!(!CancelToken::never().is_canceled());
    }
}
