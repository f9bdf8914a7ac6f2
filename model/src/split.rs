//! Work split over threads: scoped threads, and the disjoint parts of a slice each takes.

/// Runs `f` on each item of `work`, the first on this thread and the rest on threads of
/// their own.
pub(crate) fn on_threads<T: Send>(work: impl Iterator<Item = T>, f: impl Fn(T) + Sync) {
    let mut work = work.peekable();
    let Some(first) = work.next() else { return };
    if work.peek().is_none() {
        return f(first);
    }
    std::thread::scope(|scope| {
        let f = &f;
        for item in work {
            scope.spawn(move || f(item));
        }
        f(first);
    });
}

/// [`on_threads`], returning whether `f` returned true for every item.
pub(crate) fn all_on_threads<T: Send>(
    work: impl Iterator<Item = T>,
    f: impl Fn(T) -> bool + Sync,
) -> bool {
    let all = std::sync::atomic::AtomicBool::new(true);
    on_threads(work, |item| {
        if !f(item) {
            all.store(false, std::sync::atomic::Ordering::Relaxed);
        }
    });
    all.into_inner()
}

/// The first `n` values of `values`, which keeps the rest.
pub(crate) fn split_off_front<'a, T>(values: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (front, rest) = std::mem::take(values).split_at_mut(n);
    *values = rest;
    front
}

/// `values`' rows (of `width` values) split at the row boundaries `bounds` (ascending, from 0
/// to the rows' count): one slice per range, each empty where `width` is 0.
pub(crate) fn split_at_rows<'a, T>(
    mut values: &'a mut [T],
    width: usize,
    bounds: &[u32],
) -> Vec<&'a mut [T]> {
    bounds
        .windows(2)
        .map(|w| split_off_front(&mut values, (w[1] - w[0]) as usize * width))
        .collect()
}
