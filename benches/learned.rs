//! Cost of one estimate of the learned variants (`cargo bench --bench learned`): the real-time
//! kernels beside a general framework's dense batch of 100 MC-dropout passes, in one run.

use slipstream_estimator::learned::{
    self, dense_mc_dropout, passes_reference, McDropout, ModelSource, NetworkKind, INPUT,
};
use slipstream_train::candle_core::{self, Device, Tensor};
use slipstream_train::candle_nn;
use slipstream_train::DatasetConfig;
use std::hint::black_box;
use std::time::Instant;

fn percentiles(mut ns: Vec<u64>) -> (u64, u64) {
    ns.sort_unstable();
    let at = |p: f64| slipstream_stats::quantile_u64(&ns, p).round() as u64;
    (at(0.5), at(0.99))
}

fn time_each(windows: &[&[f32]], mut f: impl FnMut(&[f32])) -> (u64, u64) {
    for w in windows.iter().take(20) {
        f(w); // warm-up
    }
    percentiles(
        windows
            .iter()
            .map(|w| {
                let t = Instant::now();
                f(w);
                t.elapsed().as_nanos() as u64
            })
            .collect(),
    )
}

/// MC dropout as one dense batch in candle: the window repeated 100 times, dropout after each
/// hidden activation, mean and variance of the outputs.
fn candle_batch(bytes: &[u8]) -> impl FnMut(&[f32]) -> (f32, f32) {
    let device = Device::Cpu;
    let t = candle_core::safetensors::load_buffer(bytes, &device).unwrap();
    let get = |n: &str| t.get(n).unwrap().clone();
    let (w1, b1, w2, b2, w3, b3) = (
        get("fc1.weight").t().unwrap(),
        get("fc1.bias"),
        get("fc2.weight").t().unwrap(),
        get("fc2.bias"),
        get("fc3.weight").t().unwrap(),
        get("fc3.bias"),
    );
    move |x: &[f32]| {
        let xs = Tensor::from_slice(x, (1, INPUT), &device)
            .unwrap()
            .repeat((100, 1))
            .unwrap();
        let h1 = xs
            .matmul(&w1)
            .unwrap()
            .broadcast_add(&b1)
            .unwrap()
            .relu()
            .unwrap();
        let h1 = candle_nn::ops::dropout(&h1, 0.075).unwrap();
        let h2 = h1
            .matmul(&w2)
            .unwrap()
            .broadcast_add(&b2)
            .unwrap()
            .relu()
            .unwrap();
        let h2 = candle_nn::ops::dropout(&h2, 0.075).unwrap();
        let y = h2.matmul(&w3).unwrap().broadcast_add(&b3).unwrap();
        let mean = y.mean_all().unwrap();
        let var = y
            .broadcast_sub(&mean)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        (
            mean.to_scalar::<f32>().unwrap(),
            var.to_scalar::<f32>().unwrap(),
        )
    }
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let dataset = DatasetConfig::default().generate();
    let all: Vec<&[f32]> = (0..dataset.test.len())
        .step_by(2)
        .map(|i| dataset.test.input(i))
        .collect();
    let mut standard = learned::load(NetworkKind::Standard, &ModelSource::Shipped).unwrap();
    let dropout = learned::load(NetworkKind::Dropout, &ModelSource::Shipped).unwrap();
    let mut mc = McDropout::new(&dropout, 100, 1).unwrap();

    println!("one estimate, {} test windows each (ns):", all.len());
    println!("{:<44} {:>10} {:>10}", "", "p50", "p99");
    let (p50, p99) = time_each(&all, |w| {
        black_box(standard.forward(black_box(w)));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-s kernel (one deterministic pass)", p50, p99
    );
    let mut reduced = learned::load(NetworkKind::Reduced, &ModelSource::Shipped).unwrap();
    let (p50, p99) = time_each(&all, |w| {
        black_box(reduced.forward(black_box(w)));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        format!(
            "mlp-r kernel (one pass, {} units a layer)",
            reduced.hidden()
        ),
        p50,
        p99
    );
    let (p50, p99) = time_each(&all, |w| {
        black_box(mc.run(&dropout, black_box(w)));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-d kernel (S = 100, masks drawn)", p50, p99
    );
    // As in a sweep: the masks of estimate k read from the stream every run of the process
    // shares, drawn by the first run (here the warm-up over every window).
    learned::share_masks_across_runs();
    let mut shared = McDropout::new(&dropout, 100, 1).unwrap();
    for w in &all {
        shared.run(&dropout, w);
    }
    shared.reseed(1);
    let (p50, p99) = time_each(&all, |w| {
        black_box(shared.run(&dropout, black_box(w)));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-d kernel, masks read (batch processes)", p50, p99
    );
    let (p50, p99) = time_each(&all, |w| {
        black_box(passes_reference(&dropout, black_box(w), 100, 1));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-d one pass at a time (S = 100)", p50, p99
    );
    let few = &all[..300];
    let (p50, p99) = time_each(few, |w| {
        black_box(dense_mc_dropout(&dropout, black_box(w), 100, 1));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-d plain dense loops (S = 100)", p50, p99
    );
    let mut batch = candle_batch(learned::SHIPPED_MLP_D);
    let (p50, p99) = time_each(few, |w| {
        black_box(batch(black_box(w)));
    });
    println!(
        "{:<44} {:>10} {:>10}",
        "mlp-d candle dense batch of 100 passes", p50, p99
    );
}
