//! A global byte budget for request bodies while they are received, shared by the gRPC and
//! HTTP servers: `max_connections` and `max_concurrent_streams` bound how many bodies arrive
//! at once, and this bounds how many bytes they hold together. A body whose next frame would
//! take the bytes in receipt past `max_inflight_body_bytes` fails with an error naming the
//! setting (HTTP answers 400, gRPC an error status); its bytes are given back when the body is
//! dropped (after the server has buffered or refused it). What a request holds after receipt
//! (its message, its decoded cloud) is bounded by the worker pool: `workers` + `queue_capacity`
//! requests at most, each at most `max_message_bytes` + `max_decoded_bytes`.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context, Poll};

use bytes::Buf;

/// The bytes of request bodies in receipt, against their limit.
#[derive(Debug)]
pub struct ByteBudget {
    in_use: AtomicUsize,
    limit: usize,
}

impl ByteBudget {
    pub fn new(limit: usize) -> Arc<ByteBudget> {
        Arc::new(ByteBudget {
            in_use: AtomicUsize::new(0),
            limit,
        })
    }

    /// Bytes of bodies in receipt now.
    pub fn in_use(&self) -> usize {
        self.in_use.load(Ordering::SeqCst)
    }

    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Takes `n` bytes when they fit.
    fn take(&self, n: usize) -> bool {
        self.in_use
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |u| {
                u.checked_add(n).filter(|&t| t <= self.limit)
            })
            .is_ok()
    }

    fn give(&self, n: usize) {
        self.in_use.fetch_sub(n, Ordering::SeqCst);
    }
}

/// The error of a body refused by the budget.
#[derive(Debug)]
pub struct OverBudget {
    pub limit: usize,
}

impl std::fmt::Display for OverBudget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "request bodies being received exceed the server's max_inflight_body_bytes ({} bytes); retry later",
            self.limit
        )
    }
}

impl std::error::Error for OverBudget {}

/// A request body that counts its data frames against a [`ByteBudget`].
pub struct BudgetBody<B> {
    inner: Pin<Box<B>>,
    budget: Arc<ByteBudget>,
    held: usize,
}

impl<B> BudgetBody<B> {
    pub fn new(inner: B, budget: Arc<ByteBudget>) -> Self {
        BudgetBody {
            inner: Box::pin(inner),
            budget,
            held: 0,
        }
    }
}

impl<B> Drop for BudgetBody<B> {
    fn drop(&mut self) {
        self.budget.give(self.held);
    }
}

impl<B> http_body::Body for BudgetBody<B>
where
    B: http_body::Body,
    B::Data: Buf,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    type Data = B::Data;
    type Error = Box<dyn std::error::Error + Send + Sync>;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<B::Data>, Self::Error>>> {
        match self.inner.as_mut().poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                let n = frame.data_ref().map_or(0, |d| d.remaining());
                if n > 0 {
                    if !self.budget.take(n) {
                        return Poll::Ready(Some(Err(Box::new(OverBudget {
                            limit: self.budget.limit,
                        }))));
                    }
                    self.held += n;
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(e.into()))),
            Poll::Ready(None) => Poll::Ready(None),
            Poll::Pending => Poll::Pending,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body_util::BodyExt;

    /// A body of the given chunks, one frame each.
    struct Chunks(Vec<&'static [u8]>);

    impl http_body::Body for Chunks {
        type Data = bytes::Bytes;
        type Error = std::convert::Infallible;
        fn poll_frame(
            mut self: Pin<&mut Self>,
            _: &mut Context<'_>,
        ) -> Poll<Option<Result<http_body::Frame<bytes::Bytes>, Self::Error>>> {
            if self.0.is_empty() {
                return Poll::Ready(None);
            }
            let c = self.0.remove(0);
            Poll::Ready(Some(Ok(http_body::Frame::data(bytes::Bytes::from_static(
                c,
            )))))
        }
    }

    fn body(chunks: Vec<&'static [u8]>) -> Chunks {
        Chunks(chunks)
    }

    #[tokio::test]
    async fn bodies_share_the_budget_and_give_it_back_when_dropped() {
        let budget = ByteBudget::new(10);
        let a = BudgetBody::new(body(vec![b"12345", b"678"]), budget.clone());
        let got = a.collect().await.unwrap().to_bytes();
        assert_eq!(&got[..], b"12345678");
        // The collected body was dropped: its bytes are back.
        assert_eq!(budget.in_use(), 0);
        // Two bodies in receipt at once: the second's frame that passes the limit fails.
        let mut first = BudgetBody::new(body(vec![b"1234567"]), budget.clone());
        let frame = first.frame().await.unwrap().unwrap();
        assert_eq!(frame.data_ref().unwrap().len(), 7);
        assert_eq!(budget.in_use(), 7);
        let second = BudgetBody::new(body(vec![b"12", b"3456"]), budget.clone());
        let err = second.collect().await.err().unwrap();
        assert!(
            err.to_string()
                .contains("max_inflight_body_bytes (10 bytes)"),
            "{err}"
        );
        assert_eq!(budget.in_use(), 7);
        drop(first);
        assert_eq!(budget.in_use(), 0);
    }
}
