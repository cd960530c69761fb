//! Where mapping runs: inline on the calling thread, or on its own thread.

use super::track::TrackedPoses;
use crate::{SlamError, Threads};
use crate::loop_closure::LoopEvent;
use crate::mapping::{Keyframe, KeyframeCorrection, Mapper};
use motiongs_core::{GaussianCloud, MaskMode, Rasterizer, Se3};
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
    update: PoseUpdate,
}

impl FromMapper {
    /// What mapping holds now, and the loop corrections since the last publication.
    fn of<R: Rasterizer>(mapper: &mut Mapper<R>) -> Self {
        Self { cloud: mapper.cloud.clone(), update: PoseUpdate::of(mapper) }
    }
}

/// What a publication moves in the tracked poses: the keyframes' refined poses and the loop
/// closures since the previous publication (see [`Mapper::take_corrections`]), with the
/// loop-closure stage's events since then.
struct PoseUpdate {
    poses: Vec<(usize, Se3)>,
    corrections: Vec<Vec<KeyframeCorrection>>,
    loop_events: Vec<LoopEvent>,
}

impl PoseUpdate {
    fn of<R: Rasterizer>(mapper: &mut Mapper<R>) -> Self {
        Self { poses: mapper.poses(), corrections: mapper.take_corrections(), loop_events: mapper.take_loop_events() }
    }

    /// The refinements and loop corrections into `tracked`, the events onto `events`.
    fn apply(self, tracked: &mut TrackedPoses, events: &mut Vec<LoopEvent>) {
        tracked.refine(&self.poses);
        for closure in &self.corrections {
            tracked.follow_loop(closure);
        }
        events.extend(self.loop_events);
    }
}

type MapperResult<R> = Result<(Mapper<R>, f64), SlamError>;

/// Mapping behind one handle, inline or on its thread: keyframes are submitted in order, and the
/// maps published for them are taken in the same order at the points the session chooses
/// (the `limit` of [`MappingHandle::submit`]), whenever they arrived. The handle holds the map
/// tracking renders against ([`MappingHandle::map`]).
pub(super) struct MappingHandle<R: Rasterizer + Send + 'static> {
    runner: Runner<R>,
    /// Maps published (in keyframe order) that tracking has not taken yet.
    published: VecDeque<FromMapper>,
    /// The newest map tracking has taken, unless it is the inline mapper's own cloud (empty
    /// then): from the mapping thread, or kept inline while tracking lags mapping.
    taken: GaussianCloud,
    /// The loop-closure events of the maps taken since [`MappingHandle::take_loop_events`].
    loop_events: Vec<LoopEvent>,
}

/// Where mapping runs: on the calling thread, or on its own.
enum Runner<R: Rasterizer + Send + 'static> {
    /// Every keyframe's map is published as the keyframe is submitted. `shared`: nothing is
    /// in flight and tracking renders the mapper's own cloud (no copy).
    Inline { mapper: Box<Mapper<R>>, seconds: f64, shared: bool },
    /// `pending`: keyframes sent whose map has not arrived.
    Thread { to: mpsc::Sender<ToMapper>, from: mpsc::Receiver<Result<FromMapper, SlamError>>, handle: JoinHandle<MapperResult<R>>, pending: usize },
}

impl<R: Rasterizer + Send + 'static> MappingHandle<R> {
    /// Mapping with `mapper`, on its own thread with [`Threads::Dual`].
    pub(super) fn start(mapper: Mapper<R>, threads: Threads) -> Result<Self, SlamError> {
        let runner = match threads {
            Threads::Single => Runner::Inline { mapper: Box::new(mapper), seconds: 0.0, shared: false },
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
        Ok(Self { runner, published: VecDeque::new(), taken: empty_map(), loop_events: Vec::new() })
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

    /// The newest map tracking has taken (empty before the first).
    pub(super) fn map(&self) -> &GaussianCloud {
        match &self.runner {
            Runner::Inline { mapper, shared: true, .. } => &mapper.cloud,
            _ => &self.taken,
        }
    }

    /// Hands keyframe `kf` to mapping, with the window's `members` after it joined, then takes
    /// the oldest maps, in order, (their pose refinements into `tracked`) until at most `limit`
    /// submitted keyframes have not been taken, waiting for the mapping thread where it has not
    /// published them yet. Inline at `limit` 0 the map taken is the mapper's own cloud.
    pub(super) fn submit(&mut self, kf: Keyframe, members: Vec<usize>, limit: usize, tracked: &mut TrackedPoses) -> Result<(), SlamError> {
        match &mut self.runner {
            Runner::Thread { to, pending, .. } => {
                to.send(ToMapper::Keyframe(Box::new(kf), members)).map_err(|_| mapping_stopped())?;
                *pending += 1;
            }
            Runner::Inline { mapper, seconds, shared } => {
                if limit > 0 && *shared {
                    // Tracking goes on with the map before this keyframe.
                    self.taken = mapper.cloud.clone();
                    *shared = false;
                }
                let t = Instant::now();
                mapper.add_keyframe(kf, &members)?;
                *seconds += t.elapsed().as_secs_f64();
                if limit == 0 {
                    // The older maps' clouds are superseded; their refinements apply in order.
                    for published in self.published.drain(..) {
                        published.update.apply(tracked, &mut self.loop_events);
                    }
                    PoseUpdate::of(mapper).apply(tracked, &mut self.loop_events);
                    self.taken = empty_map();
                    *shared = true;
                    return Ok(());
                }
                self.published.push_back(FromMapper::of(mapper));
            }
        }
        self.take(limit, tracked)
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

    /// Takes the oldest maps, in order, until at most `limit` submitted keyframes have not
    /// been taken (see [`Self::submit`]).
    fn take(&mut self, limit: usize, tracked: &mut TrackedPoses) -> Result<(), SlamError> {
        let excess = self.in_flight().saturating_sub(limit);
        if let Runner::Thread { from, pending, .. } = &mut self.runner {
            while self.published.len() < excess {
                let update = from.recv().map_err(|_| mapping_stopped())?;
                *pending -= 1;
                self.published.push_back(update?);
            }
        }
        for published in self.published.drain(..excess) {
            published.update.apply(tracked, &mut self.loop_events);
            self.taken = published.cloud;
        }
        Ok(())
    }

    /// The loop-closure events of the maps taken since the last call, in order: a keyframe's
    /// events arrive with its map, so at the frame that made it a keyframe when tracking waits
    /// for each map (`mapping.max_keyframes_ahead = 0`), later otherwise.
    pub(super) fn take_loop_events(&mut self) -> Vec<LoopEvent> {
        std::mem::take(&mut self.loop_events)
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
            Runner::Inline { mapper, shared, .. } => {
                mapper.reset();
                *shared = false;
            }
        }
        self.published.clear();
        self.taken = empty_map();
        Ok(())
    }

    /// Stops mapping (waiting for the keyframes it holds), takes the pose refinements of every
    /// map published into `tracked`, and gives back the mapper (its cloud is the newest map)
    /// and the seconds it spent mapping.
    pub(super) fn finish(self, tracked: &mut TrackedPoses) -> Result<(Mapper<R>, f64), SlamError> {
        let Self { runner, mut published, mut loop_events, .. } = self;
        let (mut mapper, seconds) = match runner {
            Runner::Inline { mapper, seconds, .. } => (*mapper, seconds),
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
        // The events of maps no frame took are in the metrics (`loop_closure.events`) only.
        for p in published {
            p.update.apply(tracked, &mut loop_events);
        }
        // Inline, the corrections of the keyframe submitted last are still the mapper's.
        PoseUpdate::of(&mut mapper).apply(tracked, &mut loop_events);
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
                let reply = r.map(|_| FromMapper::of(&mut mapper));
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

fn empty_map() -> GaussianCloud {
    GaussianCloud::new(0, MaskMode::Unmasked)
}

fn mapping_stopped() -> SlamError {
    SlamError::Mapping("mapping thread stopped".into())
}
