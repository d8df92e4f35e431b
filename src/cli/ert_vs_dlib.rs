//! The ERT part of `bench vision`: our shape predictor and dlib's own `shape_predictor` on the
//! same model file, image and boxes, timed in one run (issue 12, "ERT speed is not where the
//! note put it").
//!
//! A ratio measured from two separate runs moves with whatever else the machine is doing
//! (the note of issue 4 saw dlib three times slower than an idle machine does). So dlib runs in
//! one Python process kept alive for the whole benchmark (`bench_dlib.py --serve`), both sides
//! are warmed up, and the timing alternates between them in rounds — ours then dlib's, dlib's
//! then ours — so that both see the same load. Each round gives a median per face for either
//! side and their ratio; the report gives the medians and quartiles of all fits, and the median
//! and range of the per-round ratios.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

use image::GrayImage;
use serde::Serialize;

use crate::vision::detect::DlibRect;
use crate::vision::ert::{FitScratch, ShapePredictor};

/// Quantiles of timing samples, milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub p25: f64,
    pub p75: f64,
    pub min: f64,
    pub max: f64,
    pub samples: usize,
}

impl Spread {
    pub fn of(samples: &[f64]) -> Option<Spread> {
        let mut sorted: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        Some(Spread {
            median: at(0.5),
            p25: at(0.25),
            p75: at(0.75),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            samples: sorted.len(),
        })
    }
}

/// What the comparison measured.
#[derive(Debug, Clone, Serialize)]
pub struct ErtComparison {
    pub rounds: usize,
    /// Fits of every box per round and side.
    pub iterations_per_round: u32,
    pub boxes: usize,
    /// Our time per face over every timed fit.
    pub ours_ms: Spread,
    /// dlib's time per face (Python call included, a microsecond or two).
    pub dlib_ms: Option<Spread>,
    pub dlib_version: Option<String>,
    pub dlib_status: String,
    /// Our median over dlib's, per round.
    pub ratio_per_round: Option<Spread>,
}

/// dlib's `shape_predictor` in a Python process answering rounds.
struct DlibPeer {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    version: String,
}

#[derive(serde::Deserialize)]
struct Ready {
    dlib_version: String,
}

#[derive(serde::Deserialize)]
struct Round {
    samples_ms: Vec<f64>,
}

impl DlibPeer {
    fn start(
        python: &str,
        script: &Path,
        model: &Path,
        image: &Path,
        rects: &[DlibRect],
    ) -> Result<DlibPeer, String> {
        if !script.is_file() {
            return Err(format!("dlib bench script {} not found", script.display()));
        }
        let boxes = serde_json::to_string(rects).map_err(|e| e.to_string())?;
        let mut child = Command::new(python)
            .arg(script)
            .arg("--model")
            .arg(model)
            .arg("--image")
            .arg(image)
            .arg("--boxes")
            .arg(&boxes)
            .arg("--serve")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("dlib not installed ({python} cannot run: {e})"))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            return Err("cannot talk to the dlib bench process".into());
        };
        let mut peer = DlibPeer {
            child,
            stdin,
            stdout: BufReader::new(stdout),
            version: String::new(),
        };
        match peer.read_line() {
            Ok(line) => {
                let ready: Ready = serde_json::from_str(&line)
                    .map_err(|e| format!("unreadable dlib bench output {line:?}: {e}"))?;
                peer.version = ready.dlib_version;
                Ok(peer)
            }
            Err(e) => Err(peer.failure(e)),
        }
    }

    fn read_line(&mut self) -> Result<String, String> {
        let mut line = String::new();
        match self.stdout.read_line(&mut line) {
            Ok(0) => Err("the dlib bench process ended".into()),
            Ok(_) => Ok(line),
            Err(e) => Err(format!("cannot read the dlib bench process: {e}")),
        }
    }

    /// Why the process stopped, with its exit status and error output.
    fn failure(&mut self, context: String) -> String {
        let _ = self.child.kill();
        let status = self.child.wait().ok();
        let mut stderr = String::new();
        if let Some(mut err) = self.child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut err, &mut stderr);
        }
        if status.and_then(|s| s.code()) == Some(3) {
            return "dlib not installed (python module `dlib` missing)".into();
        }
        format!("dlib bench failed ({context}): {}", stderr.trim())
    }

    /// Runs `iterations` over every box and returns one sample per call.
    fn round(&mut self, iterations: u32) -> Result<Vec<f64>, String> {
        writeln!(self.stdin, "{iterations}")
            .and_then(|()| self.stdin.flush())
            .map_err(|e| format!("cannot write to the dlib bench process: {e}"))?;
        let line = self.read_line()?;
        serde_json::from_str::<Round>(&line)
            .map(|r| r.samples_ms)
            .map_err(|e| format!("unreadable dlib round {line:?}: {e}"))
    }
}

impl Drop for DlibPeer {
    fn drop(&mut self) {
        // An empty line asks the script to stop; kill it if it does not.
        let _ = writeln!(self.stdin,);
        let _ = self.stdin.flush();
        let deadline = Instant::now() + std::time::Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Where dlib comes from and how much to time.
pub struct ComparisonSetup<'a> {
    pub python: &'a str,
    pub script: &'a Path,
    pub model_path: &'a Path,
    pub image_path: &'a Path,
    pub rounds: usize,
    pub iterations_per_round: u32,
}

/// Times `model` on `gray` and dlib on the image file, interleaved (see the module doc).
pub fn compare(
    setup: &ComparisonSetup<'_>,
    model: &ShapePredictor,
    gray: &GrayImage,
    rects: &[DlibRect],
) -> Option<ErtComparison> {
    let mut scratch = FitScratch::default();
    let mut ours_round = |iterations: u32| {
        let mut samples = Vec::with_capacity(rects.len() * iterations as usize);
        for _ in 0..iterations {
            for rect in rects {
                let start = Instant::now();
                std::hint::black_box(model.fit_with(gray, *rect, &mut scratch));
                samples.push(start.elapsed().as_secs_f64() * 1e3);
            }
        }
        samples
    };
    let (mut peer, mut dlib_status) = match DlibPeer::start(
        setup.python,
        setup.script,
        setup.model_path,
        setup.image_path,
        rects,
    ) {
        Ok(peer) => (
            Some(peer),
            "measured in the same run, interleaved".to_string(),
        ),
        Err(status) => (None, status),
    };
    // Warm-up: page the model in and fill the caches on both sides.
    ours_round(setup.iterations_per_round);
    if let Some(p) = peer.as_mut() {
        if let Err(e) = p.round(setup.iterations_per_round) {
            dlib_status = e;
            peer = None;
        }
    }
    let median = |s: &[f64]| Spread::of(s).map(|s| s.median);
    let (mut ours, mut dlib, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..setup.rounds {
        let dlib_first = round % 2 == 1;
        let mut dlib_samples = None;
        if dlib_first {
            dlib_samples = peer.as_mut().map(|p| p.round(setup.iterations_per_round));
        }
        let ours_samples = ours_round(setup.iterations_per_round);
        if !dlib_first {
            dlib_samples = peer.as_mut().map(|p| p.round(setup.iterations_per_round));
        }
        match dlib_samples {
            Some(Ok(d)) => {
                if let (Some(a), Some(b)) = (median(&ours_samples), median(&d)) {
                    ratios.push(a / b);
                }
                dlib.extend(d);
            }
            Some(Err(e)) => {
                dlib_status = e;
                peer = None;
            }
            None => {}
        }
        ours.extend(ours_samples);
    }
    let dlib_version = peer.as_ref().map(|p| p.version.clone());
    let dlib_ms = if peer.is_some() {
        Spread::of(&dlib)
    } else {
        None
    };
    Some(ErtComparison {
        rounds: setup.rounds,
        iterations_per_round: setup.iterations_per_round,
        boxes: rects.len(),
        ours_ms: Spread::of(&ours)?,
        ratio_per_round: dlib_ms.as_ref().and_then(|_| Spread::of(&ratios)),
        dlib_ms,
        dlib_version,
        dlib_status,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_quantiles_by_hand() {
        let s = Spread::of(&[5.0, 1.0, 3.0, 2.0, 4.0, f64::NAN]).unwrap();
        assert_eq!(
            (s.min, s.p25, s.median, s.p75, s.max),
            (1.0, 2.0, 3.0, 4.0, 5.0)
        );
        assert_eq!(s.samples, 5);
        assert!(Spread::of(&[]).is_none());
    }
}
