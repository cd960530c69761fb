//! Where mapping runs: inline on the calling thread, or on its own thread.

use super::track::TrackedPoses;
use crate::{SlamError, Threads};
use crate::mapping::{Keyframe, Mapper};
use motiongs_core::{GaussianCloud, Rasterizer, Se3};
use std::collections::VecDeque;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

enum ToMapper {
    Keyframe(Box<Keyframe>, Vec<usize>),
    /// Discard the map (a monocular re-initialisation); no reply.
    Reset,
    Finish,
}

struct FromMapper {
    cloud: GaussianCloud,
    poses: Vec<(usize, Se3)>,
}

type MapperResult<R> = Result<(Mapper<R>, f64), SlamError>;

/// Mapping behind one handle, inline or on its thread: keyframes are submitted in order, and the
/// maps published for them are taken in the same order at the points the session chooses
/// ([`MappingHandle::take`]), whenever they arrived.
pub(super) struct MappingHandle<R: Rasterizer + Send + 'static> {
    runner: Runner<R>,
    /// Maps published (in keyframe order) that tracking has not taken yet.
    published: VecDeque<FromMapper>,
}

/// Where mapping runs: on the calling thread, or on its own.
enum Runner<R: Rasterizer + Send + 'static> {
    /// Every keyframe's map is published as the keyframe is submitted.
    Inline { mapper: Box<Mapper<R>>, seconds: f64 },
    /// `pending`: keyframes sent whose map has not arrived.
    Thread { to: mpsc::Sender<ToMapper>, from: mpsc::Receiver<Result<FromMapper, SlamError>>, handle: JoinHandle<MapperResult<R>>, pending: usize },
}

impl<R: Rasterizer + Send + 'static> MappingHandle<R> {
    /// Mapping with `mapper`, on its own thread with [`Threads::Dual`].
    pub(super) fn start(mapper: Mapper<R>, threads: Threads) -> Result<Self, SlamError> {
        let runner = match threads {
            Threads::Single => Runner::Inline { mapper: Box::new(mapper), seconds: 0.0 },
            Threads::Dual => {
                let (to, to_rx) = mpsc::channel();
                let (from_tx, from) = mpsc::channel();
                let handle = std::thread::Builder::new()
                    .name("motiongs-mapping".into())
                    .spawn(move || mapper_thread(mapper, to_rx, from_tx))
                    .map_err(|e| SlamError::Mapping(format!("cannot start the mapping thread: {e}")))?;
                Runner::Thread { to, from, handle, pending: 0 }
            }
        };
        Ok(Self { runner, published: VecDeque::new() })
    }

    /// Collects the maps the mapping thread has published since the last call (without taking
    /// them); a mapping error surfaces here.
    pub(super) fn poll(&mut self) -> Result<(), SlamError> {
        if let Runner::Thread { from, pending, .. } = &mut self.runner {
            while let Ok(update) = from.try_recv() {
                *pending -= 1;
                self.published.push_back(update?);
            }
        }
        Ok(())
    }

    /// Hands keyframe `kf` to mapping, with the window's `members` after it joined.
    pub(super) fn submit(&mut self, kf: Keyframe, members: Vec<usize>) -> Result<(), SlamError> {
        match &mut self.runner {
            Runner::Thread { to, pending, .. } => {
                to.send(ToMapper::Keyframe(Box::new(kf), members)).map_err(|_| mapping_stopped())?;
                *pending += 1;
            }
            Runner::Inline { mapper, seconds } => {
                let t = Instant::now();
                mapper.add_keyframe(kf, &members)?;
                *seconds += t.elapsed().as_secs_f64();
                self.published.push_back(FromMapper { cloud: mapper.cloud.clone(), poses: mapper.poses() });
            }
        }
        Ok(())
    }

    /// Keyframes submitted whose map has not been taken.
    fn in_flight(&self) -> usize {
        self.published.len() + self.unpublished()
    }

    /// Keyframes submitted that mapping has not published a map for yet (0 inline).
    pub(super) fn unpublished(&self) -> usize {
        match &self.runner {
            Runner::Inline { .. } => 0,
            Runner::Thread { pending, .. } => *pending,
        }
    }

    /// Takes the oldest maps, in order, into `map` and `tracked` until at most `limit`
    /// submitted keyframes have not been taken, waiting for the mapping thread where it has not
    /// published them yet.
    pub(super) fn take(&mut self, limit: usize, map: &mut GaussianCloud, tracked: &mut TrackedPoses) -> Result<(), SlamError> {
        let excess = self.in_flight().saturating_sub(limit);
        if let Runner::Thread { from, pending, .. } = &mut self.runner {
            while self.published.len() < excess {
                let update = from.recv().map_err(|_| mapping_stopped())?;
                *pending -= 1;
                self.published.push_back(update?);
            }
        }
        for update in self.published.drain(..excess) {
            apply(update, map, tracked);
        }
        Ok(())
    }

    /// Discards the map (a monocular re-initialisation): the maps still to come are waited for
    /// and dropped, then mapping starts again empty.
    pub(super) fn reset(&mut self) -> Result<(), SlamError> {
        match &mut self.runner {
            Runner::Thread { to, from, pending, .. } => {
                for _ in 0..*pending {
                    from.recv().map_err(|_| mapping_stopped())??;
                }
                *pending = 0;
                to.send(ToMapper::Reset).map_err(|_| mapping_stopped())?;
            }
            Runner::Inline { mapper, .. } => mapper.reset(),
        }
        self.published.clear();
        Ok(())
    }

    /// Stops mapping (waiting for the keyframes it holds), takes every map published into
    /// `map` and `tracked`, and gives back the mapper and the seconds it spent mapping.
    pub(super) fn finish(self, map: &mut GaussianCloud, tracked: &mut TrackedPoses) -> Result<(Mapper<R>, f64), SlamError> {
        let Self { runner, mut published } = self;
        let (mapper, seconds) = match runner {
            Runner::Inline { mapper, seconds } => (*mapper, seconds),
            Runner::Thread { to, from, handle, .. } => {
                // A send error means the thread already ended; join tells why.
                if to.send(ToMapper::Finish).is_err() {
                    tracing::debug!("mapping thread ended before Finish");
                }
                drop(to);
                let joined = handle.join().map_err(|_| SlamError::Mapping("mapping thread panicked".into()))??;
                while let Ok(update) = from.try_recv() {
                    published.push_back(update?);
                }
                joined
            }
        };
        for update in published {
            apply(update, map, tracked);
        }
        Ok((mapper, seconds))
    }
}

fn mapper_thread<R: Rasterizer + Send + 'static>(
    mut mapper: Mapper<R>,
    to_rx: mpsc::Receiver<ToMapper>,
    from_tx: mpsc::Sender<Result<FromMapper, SlamError>>,
) -> MapperResult<R> {
    let mut secs = 0.0;
    while let Ok(msg) = to_rx.recv() {
        match msg {
            ToMapper::Keyframe(kf, window) => {
                let t = Instant::now();
                let r = mapper.add_keyframe(*kf, &window);
                secs += t.elapsed().as_secs_f64();
                let failed = r.is_err();
                let reply = r.map(|_| FromMapper { cloud: mapper.cloud.clone(), poses: mapper.poses() });
                // The session may be gone (dropped without finish): then nobody needs the map.
                if from_tx.send(reply).is_err() || failed {
                    break;
                }
            }
            ToMapper::Reset => mapper.reset(),
            ToMapper::Finish => break,
        }
    }
    Ok((mapper, secs))
}

/// Takes a map mapping published: the map, and its refinement of the keyframe poses.
fn apply(update: FromMapper, map: &mut GaussianCloud, tracked: &mut TrackedPoses) {
    *map = update.cloud;
    tracked.refine(&update.poses);
}

fn mapping_stopped() -> SlamError {
    SlamError::Mapping("mapping thread stopped".into())
}
