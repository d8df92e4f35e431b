//! Wall and thread CPU time of each fusion stage. The booth and the benchmark machines are
//! shared: wall time measures the machine's load as much as the code, the CPU time of the
//! calling thread (`CLOCK_THREAD_CPUTIME_ID`) measures the code alone. Fusion runs on one
//! thread, so the two agree on an idle machine.

use std::time::Instant;

use serde::Serialize;

/// Time spent in one stage, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Lap {
    pub wall_ms: f64,
    /// CPU time of the fusing thread; NaN where the platform has no thread clock.
    pub cpu_ms: f64,
}

impl std::ops::Add for Lap {
    type Output = Lap;
    fn add(self, other: Lap) -> Lap {
        Lap {
            wall_ms: self.wall_ms + other.wall_ms,
            cpu_ms: self.cpu_ms + other.cpu_ms,
        }
    }
}

impl std::ops::AddAssign for Lap {
    fn add_assign(&mut self, other: Lap) {
        *self = *self + other;
    }
}

/// A stopwatch for consecutive stages: each [`StageClock::lap`] returns the time since the
/// previous one.
#[derive(Debug, Clone, Copy)]
pub struct StageClock {
    wall: Instant,
    cpu_ms: f64,
}

impl StageClock {
    pub fn start() -> StageClock {
        StageClock {
            wall: Instant::now(),
            cpu_ms: thread_cpu_ms(),
        }
    }

    /// Time since the start or the last lap; the clock restarts.
    pub fn lap(&mut self) -> Lap {
        let now = StageClock::start();
        let lap = Lap {
            wall_ms: (now.wall - self.wall).as_secs_f64() * 1000.0,
            cpu_ms: now.cpu_ms - self.cpu_ms,
        };
        *self = now;
        lap
    }
}

/// CPU time consumed so far by the calling thread, milliseconds.
#[cfg(target_os = "linux")]
pub fn thread_cpu_ms() -> f64 {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec passed to it, which lives on this stack.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut now) };
    if status == 0 {
        now.tv_sec as f64 * 1e3 + now.tv_nsec as f64 / 1e6
    } else {
        f64::NAN
    }
}

#[cfg(not(target_os = "linux"))]
pub fn thread_cpu_ms() -> f64 {
    f64::NAN
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_lap_counts_cpu_time_and_an_idle_one_does_not() {
        let mut clock = StageClock::start();
        // Work until 20 ms of this thread's CPU time have passed.
        let begin = thread_cpu_ms();
        let mut x = 0u64;
        while thread_cpu_ms() - begin < 20.0 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let busy = clock.lap();
        assert!(busy.cpu_ms >= 20.0, "{busy:?}");
        // CPU time of one thread cannot exceed the wall time it spans.
        assert!(busy.wall_ms >= busy.cpu_ms - 1.0, "{busy:?}");
        std::thread::sleep(std::time::Duration::from_millis(30));
        let idle = clock.lap();
        assert!(idle.wall_ms >= 30.0, "{idle:?}");
        assert!(idle.cpu_ms < 10.0, "{idle:?}");
    }
}
