//! The control tick allocates nothing once warm: a counting global allocator (this test binary
//! only) counts the allocations of the ticking thread over many steady-state ticks of the
//! controller on the study's models (`benches/study_models.json`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use _core::{Controller, ControllerSettings, InitialCovariance, NampcSettings, Structure, Target};
use serde_json::Value;

/// Forwards to the system allocator and counts, per thread, the calls that hand out memory.
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: no counting while the thread-local is being torn down
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every method forwards its arguments unchanged to `System`, which implements
// `GlobalAlloc` correctly, so each contract (layout validity, pointer provenance, pairing of
// alloc/dealloc with the same layout) is the caller's obligation passed through to `System`.
// The counter is a `const`-initialised thread-local `Cell<u64>` without a destructor, whose
// access never allocates, so counting cannot recurse into the allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same `layout` as our caller gave us (see the impl's comment).
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: as in `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: `ptr` was allocated by `System` (through us) with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` (through us) with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

fn fixture() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/study_models.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The controller of a fixture case (the study's settings) and its recorded measurements.
fn case(fx: &Value, name: &str, decimation: usize) -> (Controller, Vec<[f64; 2]>, usize) {
    let c = &fx["cases"][name];
    let m = &fx["models"][c["model"].as_str().unwrap()];
    let s = &fx["controller"];
    let structures: Vec<Structure> = (0..2)
        .map(|i| {
            let names: Vec<&str> = m["structures"][i]
                .as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_str().unwrap())
                .collect();
            let target = Target::parse(m["targets"][i].as_str().unwrap()).unwrap();
            Structure::from_names(&names, i, 2, 2, target).unwrap()
        })
        .collect();
    let thetas: Vec<Vec<f64>> = (0..2).map(|i| floats(&m["thetas"][i])).collect();
    let horizon = c["horizon"].as_u64().unwrap() as usize;
    let mut nampc = NampcSettings::defaults(2, 2);
    nampc.horizon = horizon;
    nampc.blocks = c["blocks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_u64().unwrap() as usize)
        .collect();
    nampc.q = floats(&s["q"]);
    nampc.r_u = floats(&s["r_u"]);
    nampc.r_du = floats(&s["r_du"]);
    nampc.u_min = floats(&s["u_min"]);
    nampc.u_max = floats(&s["u_max"]);
    let settings = ControllerSettings {
        nampc,
        decimation,
        forgetting: s["forgetting"].as_f64().unwrap(),
        p0: vec![InitialCovariance::Scalar(s["p0"].as_f64().unwrap()); 2],
        trace_max: vec![None; 2],
        adapt: true,
    };
    let ctl = Controller::new(structures, &thetas, settings).unwrap();
    let y = c["y"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let v = floats(r);
            [v[0], v[1]]
        })
        .collect();
    (ctl, y, horizon)
}

/// Allocations of the ticking thread over ticks `warm..` of the replayed record.
fn steady_state_allocations(name: &str, decimation: usize, warm: usize) -> (u64, usize) {
    let fx = fixture();
    let (mut ctl, ys, horizon) = case(&fx, name, decimation);
    let reference: Vec<f64> = (0..horizon).flat_map(|_| [0.5, 0.3]).collect();
    let mut during = 0;
    let mut ticks = 0;
    for (k, y) in ys.iter().enumerate() {
        let before = allocations();
        let u = ctl.tick(y, &reference).unwrap();
        assert!(u.iter().all(|v| v.is_finite()));
        let after = allocations();
        if k >= warm {
            during += after - before;
            ticks += 1;
        }
    }
    (during, ticks)
}

#[test]
fn the_counter_counts() {
    let before = allocations();
    let v = std::hint::black_box(vec![1.0f64; 64]);
    assert_eq!(allocations() - before, 1);
    drop(v);
}

#[test]
fn a_steady_state_tick_allocates_nothing() {
    // one solve per call, study models at horizon 30 with 3 and 5 moves, the input-nonlinear
    // models (the general product-rule path and the second prediction run), and the 1 ms
    // model at horizon 300 with blocked moves; then the study's decimation 10 (hold ticks)
    for (name, decimation) in [
        ("np30_nc3", 1),
        ("np30_nc5", 1),
        ("nonlinear_np30_nc3", 1),
        ("dec1_np300_nc3_blocked", 1),
        ("np30_nc3", 10),
    ] {
        let (n, ticks) = steady_state_allocations(name, decimation, 5);
        assert!(ticks >= 300, "{name}: {ticks} ticks");
        assert_eq!(
            n, 0,
            "{name}, decimation {decimation}: {n} allocations in {ticks} ticks"
        );
    }
}
