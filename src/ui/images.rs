//! Stored frames as textures for the review: read, verified, decoded and scaled on a worker
//! thread, handed back through a bounded channel, and cached as textures by (media, size), so
//! the UI thread only uploads finished pixels and never decodes a JPEG or PNG itself.
//!
//! Requests go through a bounded queue with `try_send`: when the worker is behind, a request
//! is simply asked again on a later frame, and only what is on screen is ever asked for.

use std::collections::{HashMap, HashSet};
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender, TrySendError};

use crate::store::{MediaHash, MediaStore};

/// Requests waiting for the worker; more are asked for again on a later frame.
const QUEUE: usize = 16;
/// Textures kept; the least recently drawn go first beyond this (a 96-pixel thumbnail is
/// about 27 KB of texture, a full frame a few MB).
const MAX_TEXTURES: usize = 600;

/// What the worker made of one request.
struct Decoded {
    key: (MediaHash, u32),
    result: Result<(egui::ColorImage, [u32; 2]), String>,
}

/// A frame ready to draw, or why it cannot be.
pub enum Picture {
    Ready {
        texture: egui::TextureHandle,
        /// Pixel size of the stored frame (landmarks are in these pixels).
        original: [u32; 2],
    },
    Failed(String),
}

struct Cached {
    picture: Picture,
    last_used: u64,
}

/// The worker and the textures it produced.
pub struct ImageCache {
    requests: Option<Sender<(MediaHash, u32)>>,
    results: Receiver<Decoded>,
    pending: HashSet<(MediaHash, u32)>,
    cache: HashMap<(MediaHash, u32), Cached>,
    /// Whether a request was refused by the full queue since the last poll.
    deferred: bool,
    frame: u64,
    worker: Option<JoinHandle<()>>,
}

impl ImageCache {
    /// Starts the decoding worker on `media`.
    pub fn new(media: MediaStore) -> ImageCache {
        let (requests, request_rx) = crossbeam_channel::bounded::<(MediaHash, u32)>(QUEUE);
        let (result_tx, results) = crossbeam_channel::bounded::<Decoded>(QUEUE);
        let worker = std::thread::Builder::new()
            .name("review-images".into())
            .spawn(move || {
                for key in request_rx {
                    let result = decode(&media, &key.0, key.1);
                    if result_tx.send(Decoded { key, result }).is_err() {
                        break;
                    }
                }
            })
            .ok();
        ImageCache {
            requests: worker.is_some().then_some(requests),
            results,
            pending: HashSet::new(),
            cache: HashMap::new(),
            deferred: false,
            frame: 0,
            worker,
        }
    }

    /// Takes the worker's finished images as textures; call once per frame.
    pub fn poll(&mut self, ctx: &egui::Context) {
        self.frame += 1;
        let mut arrived = false;
        while let Ok(decoded) = self.results.try_recv() {
            arrived = true;
            self.pending.remove(&decoded.key);
            let picture = match decoded.result {
                Ok((image, original)) => Picture::Ready {
                    texture: ctx.load_texture(
                        format!("review-{}-{}", decoded.key.0, decoded.key.1),
                        image,
                        egui::TextureOptions::LINEAR,
                    ),
                    original,
                },
                Err(problem) => Picture::Failed(problem),
            };
            self.cache.insert(
                decoded.key,
                Cached {
                    picture,
                    last_used: self.frame,
                },
            );
        }
        if self.cache.len() > MAX_TEXTURES {
            let mut ages: Vec<(u64, (MediaHash, u32))> =
                self.cache.iter().map(|(k, c)| (c.last_used, *k)).collect();
            ages.sort();
            for (_, key) in ages.iter().take(self.cache.len() - MAX_TEXTURES * 3 / 4) {
                self.cache.remove(key);
            }
        }
        let deferred = std::mem::take(&mut self.deferred);
        if !self.pending.is_empty() || arrived || deferred {
            // Keep polling while the worker has work in hand.
            ctx.request_repaint_after(std::time::Duration::from_millis(30));
        }
    }

    /// The frame `media` scaled to at most `max_side` pixels, asking the worker for it when it
    /// is not cached yet (`None` meanwhile).
    pub fn get(&mut self, media: &MediaHash, max_side: u32) -> Option<&Picture> {
        let key = (*media, max_side);
        if !self.cache.contains_key(&key) && !self.pending.contains(&key) {
            match self.requests.as_ref().map(|tx| tx.try_send(key)) {
                Some(Ok(())) => {
                    self.pending.insert(key);
                }
                // Asked again on a later frame.
                Some(Err(TrySendError::Full(_))) => self.deferred = true,
                Some(Err(TrySendError::Disconnected(_))) | None => {
                    self.cache.insert(
                        key,
                        Cached {
                            picture: Picture::Failed("the image worker is not running".into()),
                            last_used: self.frame,
                        },
                    );
                }
            }
        }
        let frame = self.frame;
        self.cache.get_mut(&key).map(|cached| {
            cached.last_used = frame;
            &cached.picture
        })
    }

    /// Whether the worker still has requests in hand.
    pub fn busy(&self) -> bool {
        !self.pending.is_empty() || self.deferred
    }
}

impl Drop for ImageCache {
    fn drop(&mut self) {
        // Closing the request channel ends the worker's loop; it may be mid-decode, and its
        // result send fails once `results` is gone, so the join is short.
        self.requests = None;
        let (_, empty) = crossbeam_channel::bounded(0);
        drop(std::mem::replace(&mut self.results, empty));
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

/// Reads (hash-verified), decodes and scales one stored frame; depth maps (16-bit PNG) get the
/// booth's colour map.
fn decode(
    media: &MediaStore,
    hash: &MediaHash,
    max_side: u32,
) -> Result<(egui::ColorImage, [u32; 2]), String> {
    let bytes = media.read(hash).map_err(|e| e.to_string())?;
    let image = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .map_err(|e| format!("media {hash}: {e}"))?
        .decode()
        .map_err(|e| format!("media {hash} cannot be decoded: {e}"))?;
    let original = [image.width(), image.height()];
    let rgb = match image {
        image::DynamicImage::ImageLuma16(depth) => {
            crate::booth::depth_preview(depth.as_raw(), depth.width(), depth.height())
        }
        other => other.to_rgb8(),
    };
    let scale = (max_side as f32 / original[0].max(original[1]).max(1) as f32).min(1.0);
    let rgb = if scale < 1.0 {
        let width = ((original[0] as f32 * scale).round() as u32).max(1);
        let height = ((original[1] as f32 * scale).round() as u32).max(1);
        image::imageops::thumbnail(&rgb, width, height)
    } else {
        rgb
    };
    let color =
        egui::ColorImage::from_rgb([rgb.width() as usize, rgb.height() as usize], rgb.as_raw());
    Ok((color, original))
}
