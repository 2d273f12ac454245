//! The study-model fixture (`benches/study_models.json`, written by `benches/make_fixture.py`):
//! the identified models, the study's NAMPC settings and the recorded measurements of each
//! benchmark case, and the product's NAMPC settings (`product_controller`) with the record of
//! its closed loop (`product_cases`), turned into core objects.

use std::path::Path;

use _core::{
    Controller, ControllerSettings, InitialCovariance, NampcSettings, Structure, System, Target,
};
use serde_json::Value;

pub struct Model {
    pub names: Vec<Vec<String>>,
    pub targets: Vec<Target>,
    pub thetas: Vec<Vec<f64>>,
    /// Model period, s.
    pub dt: f64,
    /// Loop ticks per model period.
    pub decimation: usize,
    /// Loop tick, s.
    pub tick: f64,
}

impl Model {
    pub fn structures(&self) -> Vec<Structure> {
        self.names
            .iter()
            .zip(&self.targets)
            .enumerate()
            .map(|(i, (names, &t))| Structure::from_names(names, i, 2, 2, t).unwrap())
            .collect()
    }
    pub fn system(&self) -> System {
        System::new(self.structures()).unwrap()
    }
}

/// One benchmark case: its model, the controller (one solve per call), and the replay data.
pub struct Case {
    pub model: Model,
    pub horizon: usize,
    pub blocks: Vec<usize>,
    /// Measured tip angles, one per control tick.
    pub y: Vec<[f64; 2]>,
    /// Reference previews, one `horizon x 2` row-major block per control tick.
    pub previews: Vec<Vec<f64>>,
    /// Per control tick, the RLS switch to set before it (the product's dead zone); `None`:
    /// the RLS runs on every tick.
    pub adapt: Option<Vec<bool>>,
    /// The torques the recorded kernel returned on these ticks (product cases), N m.
    pub u: Option<Vec<[f64; 2]>>,
    settings: ControllerSettings,
}

impl Case {
    /// A fresh controller (decimation 1: every call is a control tick).
    pub fn controller(&self) -> Controller {
        Controller::new(
            self.model.structures(),
            &self.model.thetas,
            self.settings.clone(),
        )
        .unwrap()
    }
}

pub struct Fixture {
    root: Value,
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn pair(v: &Value) -> Vec<f64> {
    floats(v)
}

/// Rows of two values.
fn rows(v: &Value) -> Vec<[f64; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let v = floats(r);
            [v[0], v[1]]
        })
        .collect()
}

/// The NAMPC kernel settings of a fixture settings entry (`controller` or `product_controller`)
/// at the given horizon and blocks, decimation 1 (every call a control tick).
fn settings(s: &Value, horizon: usize, blocks: &[usize]) -> ControllerSettings {
    let mut nampc = NampcSettings::defaults(2, 2);
    nampc.horizon = horizon;
    nampc.horizon_start = s["horizon_start"].as_u64().unwrap_or(1) as usize;
    nampc.blocks = blocks.to_vec();
    nampc.q = pair(&s["q"]);
    nampc.r_u = pair(&s["r_u"]);
    nampc.r_du = pair(&s["r_du"]);
    nampc.u_min = pair(&s["u_min"]);
    nampc.u_max = pair(&s["u_max"]);
    nampc.gn_iterations = s["gn_iterations"].as_u64().unwrap() as usize;
    ControllerSettings {
        nampc,
        decimation: 1,
        forgetting: s["forgetting"].as_f64().unwrap(),
        p0: vec![InitialCovariance::Scalar(s["p0"].as_f64().unwrap()); 2],
        trace_max: vec![None; 2],
        adapt: true,
    }
}

fn horizon_and_blocks(c: &Value) -> (usize, Vec<usize>) {
    let horizon = c["horizon"].as_u64().unwrap() as usize;
    let blocks = c["blocks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_u64().unwrap() as usize)
        .collect();
    (horizon, blocks)
}

/// The paper's quintic reference (eq. 62): (pi/4, pi/6) reached at 4 s from rest at 0.
pub fn quintic(t: f64) -> [f64; 2] {
    let s = (t / 4.0).clamp(0.0, 1.0);
    let shape = s * s * s * (10.0 + s * (-15.0 + 6.0 * s));
    [
        shape * std::f64::consts::FRAC_PI_4,
        shape * std::f64::consts::FRAC_PI_6,
    ]
}

impl Fixture {
    pub fn load() -> Fixture {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/study_models.json");
        let text = std::fs::read_to_string(&path).expect("benches/study_models.json");
        Fixture {
            root: serde_json::from_str(&text).expect("fixture JSON"),
        }
    }

    /// `(p0, forgetting, r_u of input 1)` of the study's settings, for the floor.
    pub fn floor_params(&self) -> (f64, f64, f64) {
        let s = &self.root["controller"];
        (
            s["p0"].as_f64().unwrap(),
            s["forgetting"].as_f64().unwrap(),
            s["r_u"][0].as_f64().unwrap(),
        )
    }

    pub fn model(&self, name: &str) -> Model {
        let m = &self.root["models"][name];
        let names = m["structures"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                s.as_array()
                    .unwrap()
                    .iter()
                    .map(|n| n.as_str().unwrap().to_string())
                    .collect()
            })
            .collect();
        let targets = m["targets"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| Target::parse(t.as_str().unwrap()).unwrap())
            .collect();
        let thetas = m["thetas"].as_array().unwrap().iter().map(floats).collect();
        let dt = m["dt"].as_f64().unwrap();
        let decimation = m["decimation"].as_u64().unwrap() as usize;
        Model {
            names,
            targets,
            thetas,
            dt,
            decimation,
            tick: m["tick"].as_f64().unwrap_or(dt / decimation as f64),
        }
    }

    /// The study's NAMPC kernel settings with the case's horizon and blocks, decimation 1.
    pub fn case(&self, name: &str) -> Case {
        let c = &self.root["cases"][name];
        assert!(c.is_object(), "no case {name:?} in the fixture");
        let model = self.model(c["model"].as_str().unwrap());
        let (horizon, blocks) = horizon_and_blocks(c);
        let settings = settings(&self.root["controller"], horizon, &blocks);
        let y = rows(&c["y"]);
        let dt = model.dt;
        let previews = (0..y.len())
            .map(|k| {
                (0..horizon)
                    .flat_map(|i| quintic((k + 1 + i) as f64 * dt))
                    .collect()
            })
            .collect();
        Case {
            model,
            horizon,
            blocks,
            y,
            previews,
            adapt: None,
            u: None,
            settings,
        }
    }

    /// A product case (`product_cases`): the product's NAMPC kernel settings (the entry the case
    /// names, `product_controller`) at decimation 1, replaying the averaged measurements its
    /// kernel got at each model step, with the dead zone's RLS switch of that step and the
    /// averaged reference: row `j` of model step `s` is the mean of the quintic at
    /// `(s m + 1 + j m + i) tick`, `i = 0 .. m - 1` (`m` = the model's decimation).
    pub fn product_case(&self, name: &str) -> Case {
        let c = &self.root["product_cases"][name];
        assert!(c.is_object(), "no product case {name:?} in the fixture");
        let s = &self.root[c["controller"].as_str().unwrap()];
        let model = self.model(c["model"].as_str().unwrap());
        let (horizon, blocks) = horizon_and_blocks(c);
        assert_eq!(s["horizon"].as_u64(), Some(horizon as u64));
        assert_eq!(s["moves"].as_u64(), Some(blocks.len() as u64));
        assert_eq!(s["decimation"].as_u64(), Some(model.decimation as u64));
        let settings = settings(s, horizon, &blocks);
        let y = rows(&c["y"]);
        let adapt: Vec<bool> = c["adapt"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.as_bool().unwrap())
            .collect();
        let u = rows(&c["u"]);
        assert_eq!((adapt.len(), u.len()), (y.len(), y.len()));
        let (m, tick) = (model.decimation, model.tick);
        let previews = (0..y.len())
            .map(|step| {
                (0..horizon)
                    .flat_map(|j| {
                        let mut sum = [0.0; 2];
                        for i in 0..m {
                            let r = quintic((step * m + 1 + j * m + i) as f64 * tick);
                            sum[0] += r[0];
                            sum[1] += r[1];
                        }
                        [sum[0] / m as f64, sum[1] / m as f64]
                    })
                    .collect()
            })
            .collect();
        Case {
            model,
            horizon,
            blocks,
            y,
            previews,
            adapt: Some(adapt),
            u: Some(u),
            settings,
        }
    }
}
