//! Parallel loops for the compiled core's calls from Python, which come one after another
//! between stretches of single-threaded work (an optimiser's steps).

/// `work(i)` for each i in 0..n, answers in order of i: the calling thread starts on them at
/// once and rayon's workers join as they wake. (A `par_iter` from outside the pool hands
/// everything to the workers and blocks the caller: a few ms after their last job they are
/// asleep, and waking them cost about 1 ms a call on the development VM.)
pub fn shared_with_caller<T: Send>(n: usize, work: impl Fn(usize) -> T + Sync) -> Vec<T> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Mutex;
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let drain = || loop {
        let i = next.fetch_add(1, Ordering::Relaxed);
        if i >= n {
            break;
        }
        let answer = work(i);
        *slots[i]
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(answer);
    };
    rayon::in_place_scope(|scope| {
        // the caller and (pool size - 1) workers: as many threads drain as the pool has
        for _ in 1..rayon::current_num_threads().min(n) {
            scope.spawn(|_| drain());
        }
        drain();
    });
    slots
        .into_iter()
        .map(|slot| {
            slot.into_inner()
                .unwrap_or_else(|poisoned| poisoned.into_inner())
                .expect("every index is taken once")
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_come_in_order_for_any_count() {
        for n in [0usize, 1, 2, 3, 17, 1000] {
            let got = shared_with_caller(n, |i| i * i);
            assert_eq!(got, (0..n).map(|i| i * i).collect::<Vec<_>>());
        }
    }

    #[test]
    fn a_panic_reaches_the_caller() {
        let caught = std::panic::catch_unwind(|| {
            shared_with_caller(8, |i| if i == 5 { panic!("five") } else { i })
        });
        assert!(caught.is_err());
    }
}
