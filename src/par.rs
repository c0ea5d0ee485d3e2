//! Optional parallelism: the per-pair stages take the pipeline's worker pool (or none, for a
//! single thread) and run independent halves of their work, such as the left and the right
//! image, side by side. The results never depend on it.

/// Runs `a` and `b`, side by side on `pool` when there is one, else one after the other.
pub(crate) fn join_in<A, B, RA, RB>(pool: Option<&rayon::ThreadPool>, a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    match pool {
        Some(p) => p.install(|| rayon::join(a, b)),
        None => (a(), b()),
    }
}
