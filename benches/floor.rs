//! Tick against floor, in one run: the NAMPC control tick of the core on the study's models
//! (`benches/study_models.json`) and the plain fixed-size Rust floor of the same arithmetic
//! (`benches/common/floor.rs`), timed tick by tick in interleaved rounds so both see the same
//! machine load. Prints the median, p99 and p99.9 per tick and the ratio of the medians.
//!
//! `cargo bench --bench floor` (`-- --rounds N` to change the number of rounds; `-- --only
//! NAME` runs only the floor (`floor`) or one case, e.g. under `valgrind --tool=callgrind`).

mod common;

use std::time::Duration;

use common::{percentiles, Fixture, FloorReplay, Replay};

const PER_ROUND: usize = 200;

fn main() {
    let mut rounds = 200;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--rounds") {
        rounds = args[i + 1].parse().expect("--rounds N");
    }
    let only = args
        .iter()
        .position(|a| a == "--only")
        .map(|i| args[i + 1].clone());
    let fx = Fixture::load();
    let (p0, lam, r_u) = fx.floor_params();
    let mut floor = FloorReplay::new(&fx.case("np30_nc3"), p0, lam, r_u);
    let names = [
        "np30_nc3",
        "np30_nc5",
        "nonlinear_np30_nc3",
        "dec1_np300_nc3_blocked",
    ];
    let names: Vec<&str> = names
        .into_iter()
        .filter(|n| only.as_deref().is_none_or(|o| o == *n))
        .collect();
    let run_floor = only.as_deref().is_none_or(|o| o == "floor");
    let mut replays: Vec<Replay> = names.iter().map(|n| Replay::new(fx.case(n))).collect();
    let mut floor_t: Vec<Duration> = Vec::new();
    let mut tick_t: Vec<Vec<Duration>> = vec![Vec::new(); names.len()];
    for round in 0..rounds {
        for _ in 0..PER_ROUND * usize::from(run_floor) {
            floor_t.push(floor.tick_timed());
        }
        for (r, t) in replays.iter_mut().zip(tick_t.iter_mut()) {
            // the 300-step case costs ~10x more: fewer ticks per round
            let n = if r.case.horizon > 100 {
                PER_ROUND / 10
            } else {
                PER_ROUND
            };
            for _ in 0..n {
                t.push(r.tick_timed());
            }
        }
        if round == 0 {
            // warm-up round
            floor_t.clear();
            tick_t.iter_mut().for_each(Vec::clear);
        }
    }
    let ps = [50.0, 99.0, 99.9];
    if !run_floor {
        floor_t.push(Duration::from_secs(1));
    }
    let f = percentiles(&mut floor_t, &ps);
    println!(
        "per tick (us), {} ticks each, {} rounds",
        floor_t.len(),
        rounds
    );
    println!(
        "{:<34}{:>9}{:>9}{:>9}{:>14}",
        "", "median", "p99", "p99.9", "median/floor"
    );
    println!(
        "{:<34}{:>9.3}{:>9.3}{:>9.3}{:>14.2}",
        "floor (plain Rust, np30 nc3)", f[0], f[1], f[2], 1.0
    );
    for (name, t) in names.iter().zip(tick_t.iter_mut()) {
        let v = percentiles(t, &ps);
        println!(
            "{:<34}{:>9.3}{:>9.3}{:>9.3}{:>14.2}",
            format!("tick {name}"),
            v[0],
            v[1],
            v[2],
            v[0] / f[0]
        );
    }
}
