//! The viewer: a single page, written by us in plain JavaScript modules
//! (`web/` in the repository), embedded in the binary so that `serve` needs
//! nothing from the network. Besides the page's files this module holds the
//! examples the page offers (`examples/*.json`, embedded likewise) and the
//! [`Scene`] of a solved job: what the page needs to draw the body that the
//! result document does not carry (its feature points, its key poses,
//! whether the motion is closed).

use serde::Serialize;

use crate::motion::{Closure, Pose};
use crate::schema::{QuaternionOut, ValidJob};

/// The page at `/`.
pub const INDEX_HTML: &str = include_str!("../../web/index.html");

/// The page may load nothing but its own files and talk to nothing but its
/// own server: no CDN, no fonts, no frames, no plugins. Inline scripts and
/// styles are refused too, so an injected `<script>` cannot run. `data:`
/// images are allowed for the page's empty icon, which spares the browser
/// a request for `/favicon.ico` (a 404). Downloads (links to `blob:` URLs
/// of documents the page fetched) are navigations, which no directive here
/// governs.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; img-src 'self' data:; connect-src 'self'; \
     base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/// A file of the page other than `index.html`, served at `/web/{name}`.
pub struct Asset {
    pub name: &'static str,
    pub media_type: &'static str,
    pub text: &'static str,
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file of the page besides `index.html`.
pub const ASSETS: &[Asset] = &[
    Asset {
        name: "viewer.css",
        media_type: "text/css; charset=utf-8",
        text: include_str!("../../web/viewer.css"),
    },
    Asset {
        name: "main.js",
        media_type: JS,
        text: include_str!("../../web/main.js"),
    },
    Asset {
        name: "api.js",
        media_type: JS,
        text: include_str!("../../web/api.js"),
    },
    Asset {
        name: "motion.js",
        media_type: JS,
        text: include_str!("../../web/motion.js"),
    },
    Asset {
        name: "view3d.js",
        media_type: JS,
        text: include_str!("../../web/view3d.js"),
    },
    Asset {
        name: "plots.js",
        media_type: JS,
        text: include_str!("../../web/plots.js"),
    },
];

/// The page's file `name`, if it has one.
pub fn asset(name: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|asset| asset.name == name)
}

/// The repository's example jobs, by name (the file name without `.json`).
pub const EXAMPLES: &[(&str, &str)] = &[
    (
        "approximation",
        include_str!("../../examples/approximation.json"),
    ),
    (
        "export-demo",
        include_str!("../../examples/export-demo.json"),
    ),
    (
        "fig1-around-post",
        include_str!("../../examples/fig1-around-post.json"),
    ),
    ("fig1-e1", include_str!("../../examples/fig1-e1.json")),
    ("fig1-e2", include_str!("../../examples/fig1-e2.json")),
    (
        "fig1-tension",
        include_str!("../../examples/fig1-tension.json"),
    ),
    ("fig2-e2", include_str!("../../examples/fig2-e2.json")),
    (
        "issue-example",
        include_str!("../../examples/issue-example.json"),
    ),
    (
        "pick-and-place",
        include_str!("../../examples/pick-and-place.json"),
    ),
    (
        "pick-and-place-e3",
        include_str!("../../examples/pick-and-place-e3.json"),
    ),
    (
        "stream-smoothing",
        include_str!("../../examples/stream-smoothing.json"),
    ),
];

/// The example job `name`, as its file has it.
pub fn example(name: &str) -> Option<&'static str> {
    EXAMPLES
        .iter()
        .find(|(known, _)| *known == name)
        .map(|(_, text)| *text)
}

/// What a viewer needs, besides the result document, to draw a solved job.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scene {
    /// The feature points in body coordinates, as the solver used them (a
    /// body given as a mass distribution has its six equivalent points).
    pub points: Vec<[f64; 3]>,
    /// One weight per point.
    pub weights: Vec<f64>,
    /// The feature point whose path a picture draws (`output.plot_point`).
    pub plot_point: usize,
    /// The energy's weights, `e2 * E2 + e1 * E1`.
    pub energy: SceneEnergy,
    pub closed: bool,
    /// The period of a closed motion; `None` for an open one.
    pub period: Option<f64>,
    /// The key poses of the job, in its order (normalized as validation
    /// took them).
    pub keys: Vec<SceneKey>,
    /// The barycenter in body coordinates.
    pub barycenter: [f64; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SceneEnergy {
    pub e3: f64,
    pub e2: f64,
    pub e1: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SceneKey {
    pub time: f64,
    pub rotation: QuaternionOut,
    pub translation: [f64; 3],
    /// `Some` for an approximated key, `None` for an interpolated one.
    pub weight: Option<f64>,
}

fn array(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

fn key(time: f64, pose: &Pose, weight: Option<f64>) -> SceneKey {
    SceneKey {
        time,
        rotation: QuaternionOut::from(&pose.rotation),
        translation: array(&pose.translation),
        weight,
    }
}

/// The scene of a job.
pub fn scene(job: &ValidJob) -> Scene {
    let problem = job.problem();
    let body = &problem.body;
    let (points, weights) = body
        .feature_points()
        .iter()
        .map(|(point, weight)| (array(point), *weight))
        .unzip();
    let period = match problem.closure {
        Closure::Open => None,
        Closure::Closed { period } => Some(period),
    };
    Scene {
        points,
        weights,
        plot_point: job.plot_point(),
        energy: SceneEnergy {
            e3: problem.energy.e3,
            e2: problem.energy.e2,
            e1: problem.energy.e1,
        },
        closed: period.is_some(),
        period,
        keys: problem
            .keys
            .iter()
            .map(|k| key(k.time, &k.pose, k.weight))
            .collect(),
        barycenter: array(&body.barycenter()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_example_in_the_repository_is_offered() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
        let mut on_disk: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|entry| {
                let name = entry.unwrap().file_name().into_string().unwrap();
                name.strip_suffix(".json").map(str::to_owned)
            })
            .collect();
        on_disk.sort();
        let offered: Vec<&str> = EXAMPLES.iter().map(|(name, _)| *name).collect();
        assert_eq!(offered, on_disk);
        for (name, text) in EXAMPLES {
            let file = std::fs::read_to_string(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("examples")
                    .join(format!("{name}.json")),
            )
            .unwrap();
            assert_eq!(*text, file, "{name}");
        }
    }

    #[test]
    fn every_file_the_page_names_is_served() {
        let mut texts = vec![INDEX_HTML];
        texts.extend(ASSETS.iter().map(|a| a.text));
        let mut named = 0;
        for text in texts {
            // Every quoted `/web/NAME` or `./NAME` ending in .js or .css.
            for quoted in text.split(['"', '\'']) {
                let name = quoted
                    .strip_prefix("/web/")
                    .or_else(|| quoted.strip_prefix("./"));
                if let Some(name) = name
                    && (name.ends_with(".js") || name.ends_with(".css"))
                {
                    assert!(asset(name).is_some(), "{name} is named but not served");
                    named += 1;
                }
            }
        }
        assert!(named >= ASSETS.len(), "only {named} files named");
        assert!(asset("nothing.js").is_none());
    }
}
