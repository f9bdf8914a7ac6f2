//! The threads that own emulators, for every algorithm and for evaluation: each makes its own
//! emulators (ALE's emulator is not `Send`, so it lives on the thread that plays it), then
//! answers the jobs it is sent, one at a time, in order. REINFORCE sends each thread an
//! episode to play; A2C and PPO a rollout of T steps on the thread's share of the N emulators;
//! evaluation asks each thread to play games until none are left.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::thread::Scope;

use anyhow::{anyhow, Result};

/// Threads, each with its emulators, answering jobs `J` with `T`s.
pub struct EmulatorThreads<J, T> {
    jobs: Vec<Sender<J>>,
    answers: Vec<Receiver<Result<T>>>,
}

impl<J: Send, T: Send> EmulatorThreads<J, T> {
    /// Starts `count` threads in `scope`. Thread `i` makes its emulators with `make(i)` and
    /// answers each job with `work(emulators, job)`; the job is dropped before the answer is
    /// sent (the weights it shares are let go of before the optimizer steps them). Returns
    /// once every thread has made its emulators; a thread that could not answers every job
    /// with why.
    pub fn start<'scope, W>(
        scope: &'scope Scope<'scope, '_>,
        count: usize,
        make: impl Fn(usize) -> Result<W> + Clone + Send + 'scope,
        work: impl Fn(&mut W, J) -> Result<T> + Clone + Send + 'scope,
    ) -> Self
    where
        J: 'scope,
        T: 'scope,
    {
        let (mut jobs, mut answers) = (Vec::new(), Vec::new());
        let (ready_tx, ready_rx) = channel::<()>();
        for i in 0..count {
            let (job_tx, job_rx) = channel::<J>();
            let (answer_tx, answer_rx) = channel::<Result<T>>();
            let (ready_tx, make, work) = (ready_tx.clone(), make.clone(), work.clone());
            scope.spawn(move || {
                let made = make(i);
                let _ = ready_tx.send(());
                drop(ready_tx);
                let mut emulators = match made {
                    Ok(emulators) => emulators,
                    Err(e) => {
                        let message = format!("{e:#}");
                        for _ in job_rx {
                            if answer_tx.send(Err(anyhow!("{message}"))).is_err() {
                                return;
                            }
                        }
                        return;
                    }
                };
                for job in job_rx {
                    if answer_tx.send(work(&mut emulators, job)).is_err() {
                        return;
                    }
                }
            });
            jobs.push(job_tx);
            answers.push(answer_rx);
        }
        drop(ready_tx);
        for _ in 0..count {
            if ready_rx.recv().is_err() {
                break; // a thread died before its emulators were made
            }
        }
        Self { jobs, answers }
    }

    /// Threads started.
    pub fn len(&self) -> usize {
        self.jobs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.jobs.is_empty()
    }

    /// Sends each job to a thread of its own, the first to thread 0, and returns their answers
    /// in the same order once all have come (the first failure, if any).
    pub fn run(&self, jobs: impl IntoIterator<Item = J>) -> Result<Vec<T>> {
        self.run_beside(jobs, || ()).map(|((), answers)| answers)
    }

    /// [`Self::run`], with `meanwhile` run on this thread while the threads play; returns what
    /// it returns beside their answers.
    pub fn run_beside<R>(
        &self,
        jobs: impl IntoIterator<Item = J>,
        meanwhile: impl FnOnce() -> R,
    ) -> Result<(R, Vec<T>)> {
        let mut sent = 0;
        for (job, thread) in jobs.into_iter().zip(&self.jobs) {
            thread
                .send(job)
                .map_err(|_| anyhow!("an emulator thread stopped"))?;
            sent += 1;
        }
        let here = meanwhile();
        // Every answer is taken, failures too, so that none is left for the next jobs.
        let answers: Vec<Result<T>> = self.answers[..sent]
            .iter()
            .map(|answers| {
                answers
                    .recv()
                    .map_err(|_| anyhow!("an emulator thread stopped"))?
            })
            .collect();
        Ok((here, answers.into_iter().collect::<Result<_>>()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_thread_answers_its_jobs_with_its_own_emulators_in_order() {
        std::thread::scope(|scope| {
            // The "emulator" of thread i counts the jobs it has played, from i * 100.
            let make = |i: usize| Ok(i * 100);
            let work = |count: &mut usize, job: u32| {
                *count += 1;
                Ok((*count, job))
            };
            let threads = EmulatorThreads::start(scope, 3, make, work);
            assert_eq!(threads.len(), 3);
            assert_eq!(
                threads.run([7, 8, 9]).unwrap(),
                vec![(1, 7), (101, 8), (201, 9)]
            );
            // Fewer jobs than threads go to the first threads.
            assert_eq!(threads.run([5]).unwrap(), vec![(2, 5)]);
            assert_eq!(threads.run([1, 2]).unwrap(), vec![(3, 1), (102, 2)]);
        });
    }

    #[test]
    fn a_thread_that_could_not_make_its_emulators_answers_with_why() {
        std::thread::scope(|scope| {
            let make = |i: usize| {
                if i == 1 {
                    Err(anyhow!("no ROM for thread {i}"))
                } else {
                    Ok(())
                }
            };
            let work = |_: &mut (), job: u32| Ok(job);
            let threads = EmulatorThreads::start(scope, 2, make, work);
            let error = threads.run([1, 2]).unwrap_err();
            assert_eq!(error.to_string(), "no ROM for thread 1");
            // And goes on doing so; the other thread still plays.
            assert!(threads.run([3, 4]).is_err());
            assert_eq!(threads.run([5]).unwrap(), vec![5]);
        });
    }

    fn no_emulator(_: usize) -> Result<()> {
        Ok(())
    }

    /// A job that fails when it is negative.
    fn fails_if_negative(_: &mut (), job: i32) -> Result<i32> {
        if job < 0 {
            Err(anyhow!("job {job} failed"))
        } else {
            Ok(job)
        }
    }

    #[test]
    fn a_failed_job_is_reported_and_the_thread_goes_on() {
        std::thread::scope(|scope| {
            let threads = EmulatorThreads::start(scope, 1, no_emulator, fails_if_negative);
            assert_eq!(threads.run([-1]).unwrap_err().to_string(), "job -1 failed");
            assert_eq!(threads.run([2]).unwrap(), vec![2]);
        });
    }

    #[test]
    fn a_failure_on_an_early_thread_leaves_no_answer_behind() {
        std::thread::scope(|scope| {
            let threads = EmulatorThreads::start(scope, 2, no_emulator, fails_if_negative);
            assert!(threads.run([-1, 1]).is_err());
            let (here, answers) = threads.run_beside([2, 3], || "meanwhile").unwrap();
            assert_eq!((here, answers), ("meanwhile", vec![2, 3]));
        });
    }
}
