//! The dropout masks of a seed, drawn once per process and read by every run.
//!
//! A kernel's masks depend on nothing but its seed, its number of passes and the drop rate:
//! how many units a pass drops is drawn, not decided by the window. Every run of a sweep or
//! an evaluation reseeds its `mlp-d` or `kal` with the same seed, so estimate k of every run
//! drops the same units, and drawing them is half the cost of an estimate. In a process that
//! shares them ([`share_masks_across_runs`]), the first run to reach an estimate draws its
//! masks into a chunk that every later run reads; the answers are the same to the bit.
//!
//! Off by default: a chunk is drawn when first needed, a burst of work and an allocation that
//! a real-time loop must not take. The batch commands (`sim`, `eval`, `sweep`, `replay`,
//! `train`) turn it on.

use super::dropout::{draw_pass, GapSampler};
use super::network::HIDDEN;
use rand::rngs::Xoshiro256PlusPlus;
use rand::SeedableRng;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// Estimates in a chunk of the stream.
const CHUNK: usize = 64;
/// Chunks a stream holds at most: 10,240 estimates, 51 s of a run at one estimate per 5 ms
/// (99 % of the generalisation sweep's runs stop sooner), about 40 MB at 100 passes. Later
/// estimates are drawn by the kernel itself, from where the stream stops.
const CHUNKS: usize = 160;

static SHARE: AtomicBool = AtomicBool::new(false);
static STREAMS: Mutex<Vec<Arc<MaskStream>>> = Mutex::new(Vec::new());

/// From now on, MC-dropout kernels built in this process read their masks from the shared
/// stream of their seed instead of drawing them. For batch work; leave it off in a real-time
/// process.
pub fn share_masks_across_runs() {
    SHARE.store(true, Ordering::Relaxed);
}

/// The masks of one seed, passes and drop rate, in chunks drawn on first use.
#[derive(Debug)]
pub(crate) struct MaskStream {
    seed: u64,
    passes: usize,
    p: f32,
    gaps: GapSampler,
    chunks: Box<[OnceLock<Chunk>]>,
}

/// `CHUNK` estimates' masks.
#[derive(Debug)]
struct Chunk {
    /// Every pass's hidden-1 drops then hidden-2 drops, in order.
    units: Vec<u8>,
    /// Per pass: how many hidden-1 and hidden-2 units it drops.
    counts: Vec<[u8; 2]>,
    /// Per estimate: where its first pass starts in `units`.
    starts: Vec<usize>,
    /// The generator after the chunk's last draw.
    end: Xoshiro256PlusPlus,
}

impl MaskStream {
    /// The process's stream for these settings, if sharing is on.
    pub(crate) fn shared(seed: u64, passes: usize, p: f32) -> Option<Arc<Self>> {
        if !SHARE.load(Ordering::Relaxed) {
            return None;
        }
        let mut streams = STREAMS.lock().unwrap_or_else(|e| e.into_inner());
        let found = streams
            .iter()
            .find(|s| s.seed == seed && s.passes == passes && s.p.to_bits() == p.to_bits());
        if let Some(stream) = found {
            return Some(Arc::clone(stream));
        }
        let stream = Arc::new(Self::new(seed, passes, p, CHUNKS));
        streams.push(Arc::clone(&stream));
        Some(stream)
    }

    /// A stream of `chunks` chunks, none drawn yet.
    pub(crate) fn new(seed: u64, passes: usize, p: f32, chunks: usize) -> Self {
        assert!(chunks > 0, "a stream holds at least one chunk");
        Self {
            seed,
            passes,
            p,
            gaps: GapSampler::new(f64::from(p)),
            chunks: (0..chunks).map(|_| OnceLock::new()).collect(),
        }
    }

    /// Estimates the stream holds.
    pub(crate) fn len(&self) -> usize {
        CHUNK * self.chunks.len()
    }

    /// The generator after the stream's last draw.
    pub(crate) fn end(&self) -> Xoshiro256PlusPlus {
        self.chunk(self.chunks.len() - 1).end.clone()
    }

    /// A reader of estimate `k`'s masks, `None` past the end of the stream.
    pub(crate) fn estimate(&self, k: usize) -> Option<StreamReader<'_>> {
        if k >= self.len() {
            return None;
        }
        let chunk = self.chunk(k / CHUNK);
        let (first, last) = (k % CHUNK * self.passes, (k % CHUNK + 1) * self.passes);
        Some(StreamReader {
            units: &chunk.units[chunk.starts[k % CHUNK]..],
            counts: &chunk.counts[first..last],
        })
    }

    /// Chunk `i`, drawn on first use from where chunk `i − 1` ended.
    fn chunk(&self, i: usize) -> &Chunk {
        self.chunks[i].get_or_init(|| {
            let mut rng = match i {
                0 => Xoshiro256PlusPlus::seed_from_u64(self.seed),
                _ => self.chunk(i - 1).end.clone(),
            };
            let mut units = Vec::with_capacity(CHUNK * self.passes * 40);
            let mut counts = Vec::with_capacity(CHUNK * self.passes);
            let mut starts = Vec::with_capacity(CHUNK);
            let mut second = Vec::with_capacity(HIDDEN);
            for _ in 0..CHUNK {
                starts.push(units.len());
                for _ in 0..self.passes {
                    let mut first = 0u8;
                    second.clear();
                    draw_pass(
                        &self.gaps,
                        &mut rng,
                        |u| {
                            units.push(u as u8);
                            first += 1;
                        },
                        |u| second.push(u as u8),
                    );
                    counts.push([first, second.len() as u8]);
                    units.extend_from_slice(&second);
                }
            }
            Chunk {
                units,
                counts,
                starts,
                end: rng,
            }
        })
    }
}

/// One estimate's masks, read pass by pass.
pub(crate) struct StreamReader<'a> {
    units: &'a [u8],
    counts: &'a [[u8; 2]],
}

impl StreamReader<'_> {
    /// Hands the next pass's hidden-1 drops, then its hidden-2 drops, to the two sinks.
    #[inline(always)]
    pub(crate) fn next_pass(
        &mut self,
        mut hidden1: impl FnMut(usize),
        mut hidden2: impl FnMut(usize),
    ) {
        let ([first, second], rest) = self.counts.split_first().expect("a pass per count");
        let (first, second) = (usize::from(*first), usize::from(*second));
        for &u in &self.units[..first] {
            hidden1(usize::from(u));
        }
        for &u in &self.units[first..first + second] {
            hidden2(usize::from(u));
        }
        self.units = &self.units[first + second..];
        self.counts = rest;
    }
}
