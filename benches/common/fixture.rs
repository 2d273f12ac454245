//! The study-model fixture (`benches/study_models.json`, written by `benches/make_fixture.py`):
//! the identified models, the study's NAMPC settings and the recorded measurements of each
//! benchmark case, turned into core objects.

use std::path::Path;

use _core::{
    Controller, ControllerSettings, InitialCovariance, NampcSettings, Structure, System, Target,
};
use serde_json::Value;

pub struct Model {
    pub names: Vec<Vec<String>>,
    pub targets: Vec<Target>,
    pub thetas: Vec<Vec<f64>>,
    pub dt: f64,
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
        Model {
            names,
            targets,
            thetas,
            dt: m["dt"].as_f64().unwrap(),
        }
    }

    /// The study's NAMPC kernel settings with the case's horizon and blocks, decimation 1.
    pub fn case(&self, name: &str) -> Case {
        let c = &self.root["cases"][name];
        let s = &self.root["controller"];
        let model = self.model(c["model"].as_str().unwrap());
        let horizon = c["horizon"].as_u64().unwrap() as usize;
        let blocks: Vec<usize> = c["blocks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b.as_u64().unwrap() as usize)
            .collect();
        let mut nampc = NampcSettings::defaults(2, 2);
        nampc.horizon = horizon;
        nampc.blocks = blocks.clone();
        nampc.q = pair(&s["q"]);
        nampc.r_u = pair(&s["r_u"]);
        nampc.r_du = pair(&s["r_du"]);
        nampc.u_min = pair(&s["u_min"]);
        nampc.u_max = pair(&s["u_max"]);
        nampc.gn_iterations = s["gn_iterations"].as_u64().unwrap() as usize;
        let settings = ControllerSettings {
            nampc,
            decimation: 1,
            forgetting: s["forgetting"].as_f64().unwrap(),
            p0: vec![InitialCovariance::Scalar(s["p0"].as_f64().unwrap()); 2],
            trace_max: vec![None; 2],
            adapt: true,
        };
        let y: Vec<[f64; 2]> = c["y"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                let v = floats(r);
                [v[0], v[1]]
            })
            .collect();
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
            settings,
        }
    }
}
