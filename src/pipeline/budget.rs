//! Bounded memory: at most `max_pictures_in_flight` decoded pictures at once (an 80-Mpixel
//! 16-bit picture is 160 MB), whatever rayon's thread count.
//!
//! A worker acquires a [`Permit`] for the pictures it is about to decode (a tracking pair
//! takes two, all at once, so two workers can never each hold half of what they need) and
//! releases it by dropping the permit when the pictures are freed. Acquire outside nested
//! parallel work: a blocked worker only waits, it never holds what another one needs.

use std::sync::{Condvar, Mutex};

/// A counting semaphore over decoded pictures.
pub struct PictureBudget {
    limit: usize,
    in_use: Mutex<usize>,
    freed: Condvar,
}

impl PictureBudget {
    /// A budget of `limit` pictures (at least one).
    pub fn new(limit: usize) -> PictureBudget {
        PictureBudget {
            limit: limit.max(1),
            in_use: Mutex::new(0),
            freed: Condvar::new(),
        }
    }

    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Wait until `n` pictures fit and take them; more than the limit takes the whole budget.
    pub fn acquire(&self, n: usize) -> Permit<'_> {
        let n = n.min(self.limit);
        let mut in_use = self.in_use.lock().expect("budget lock");
        while *in_use + n > self.limit {
            in_use = self.freed.wait(in_use).expect("budget lock");
        }
        *in_use += n;
        Permit { budget: self, n }
    }
}

/// Pictures taken from a [`PictureBudget`]; given back on drop.
pub struct Permit<'a> {
    budget: &'a PictureBudget,
    n: usize,
}

impl Drop for Permit<'_> {
    fn drop(&mut self) {
        let mut in_use = self.budget.in_use.lock().expect("budget lock");
        *in_use -= self.n;
        self.budget.freed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn never_more_pictures_in_flight_than_the_limit() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(6)
            .build()
            .unwrap();
        let budget = PictureBudget::new(3);
        let (now, peak, done) = (
            AtomicUsize::new(0),
            AtomicUsize::new(0),
            AtomicUsize::new(0),
        );
        pool.install(|| {
            (0..48).into_par_iter().for_each(|k| {
                let n = 1 + k % 2;
                let _permit = budget.acquire(n);
                let held = now.fetch_add(n, Ordering::SeqCst) + n;
                peak.fetch_max(held, Ordering::SeqCst);
                std::thread::sleep(std::time::Duration::from_millis(2));
                now.fetch_sub(n, Ordering::SeqCst);
                done.fetch_add(1, Ordering::SeqCst);
            })
        });
        assert_eq!(done.into_inner(), 48);
        let peak = peak.into_inner();
        assert!(peak <= 3, "peak {peak}");
        assert!(peak >= 2, "work overlapped: peak {peak}");
    }

    #[test]
    fn a_request_over_the_limit_takes_the_whole_budget() {
        let budget = PictureBudget::new(2);
        let all = budget.acquire(5);
        assert_eq!(all.n, 2);
        drop(all);
        let _a = budget.acquire(1);
        let _b = budget.acquire(1);
        assert_eq!(*budget.in_use.lock().unwrap(), 2);
        assert_eq!(PictureBudget::new(0).limit(), 1);
    }
}
