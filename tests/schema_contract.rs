//! The job schema of `api/openapi.yaml` against the parser, case by case
//! from the spec (in the manner of schemathesis's negative cases): for every
//! object the spec declares inside a job, an unknown member, a value of a
//! type the spec does not allow, and a missing required member must each be
//! refused (422) with a pointer at that member; `null` for a member the spec
//! makes optional must be taken as the member left out.

use std::collections::BTreeSet;
use std::sync::OnceLock;

use motion_design::schema::{Limits, ProblemDetails, ValidJob, parse_job};
use serde_json::{Value, json};

mod common;

fn spec() -> &'static Value {
    static SPEC: OnceLock<Value> = OnceLock::new();
    SPEC.get_or_init(|| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("api/openapi.yaml");
        let text = std::fs::read_to_string(path).expect("api/openapi.yaml");
        serde_yaml_ng::from_str(&text).expect("the spec is YAML")
    })
}

/// The schema at `at` (a JSON pointer into the spec), following `$ref`s,
/// and where it was found.
fn resolve(at: String) -> (&'static Value, String) {
    let doc = spec();
    let mut node: &Value = doc
        .pointer(&at)
        .unwrap_or_else(|| panic!("no schema at {at}"));
    let mut at = at;
    while let Some(reference) = node.get("$ref").and_then(Value::as_str) {
        at = reference.trim_start_matches('#').to_string();
        node = doc
            .pointer(&at)
            .unwrap_or_else(|| panic!("dangling {reference}"));
    }
    (node, at)
}

/// The branches of a schema's `oneOf`, `allOf` and `anyOf`: each branch
/// and where it is.
fn branches(node: &'static Value, at: &str) -> Vec<(&'static Value, String)> {
    let mut found = Vec::new();
    for keyword in ["oneOf", "allOf", "anyOf"] {
        for (i, part) in node
            .get(keyword)
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .enumerate()
        {
            found.push((part, format!("{at}/{keyword}/{i}")));
        }
    }
    found
}

/// A `required`-only branch names a form of an object, not a type.
fn is_form(branch: &Value) -> bool {
    branch.get("type").is_none() && branch.get("$ref").is_none()
}

/// The JSON types a schema admits (through `type` and its branches).
fn types(at: &str) -> BTreeSet<String> {
    let (node, at) = resolve(at.to_string());
    let mut found = BTreeSet::new();
    match node.get("type") {
        Some(Value::String(one)) => {
            found.insert(one.clone());
        }
        Some(Value::Array(many)) => {
            found.extend(many.iter().filter_map(Value::as_str).map(String::from));
        }
        _ => {}
    }
    for (branch, branch_at) in branches(node, &at) {
        if !is_form(branch) {
            found.extend(types(&branch_at));
        }
    }
    found
}

/// The first schema at `at` or among its branches that has `keyword`, and
/// where it is.
fn with_keyword(at: &str, keyword: &str) -> Option<(&'static Value, String)> {
    let (node, at) = resolve(at.to_string());
    if node.get(keyword).is_some() {
        return Some((node, at));
    }
    branches(node, &at)
        .into_iter()
        .find_map(|(_, branch_at)| with_keyword(&branch_at, keyword))
}

/// The object schema of `at` (itself, or its branch of a `oneOf`/`allOf`).
fn object_schema(at: &str) -> Option<(&'static Value, String)> {
    with_keyword(at, "properties")
}

/// The schema of an array's items, if `at` is an array schema.
fn items_schema(at: &str) -> Option<String> {
    with_keyword(at, "items").map(|(_, at)| format!("{at}/items"))
}

/// The members an object must have: its own `required`, and those of the
/// form (`oneOf` branch of `required` lists) the instance is written in.
/// The second says whether they come from a form.
fn required_members(schema: &Value, instance: &Value) -> Vec<(String, bool)> {
    let names = |v: &Value| -> Vec<String> {
        v.get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .map(String::from)
            .collect()
    };
    let mut required: Vec<(String, bool)> = names(schema).into_iter().map(|n| (n, false)).collect();
    let forms: Vec<Vec<String>> = schema
        .get("oneOf")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .filter(|branch| is_form(branch))
        .map(names)
        .collect();
    let present = |name: &String| instance.get(name).is_some_and(|v| !v.is_null());
    if let Some(form) = forms.iter().find(|form| form.iter().all(present)) {
        required.extend(form.iter().map(|n| (n.clone(), true)));
    }
    required
}

/// An object of the job, where it is and which schema the spec gives it.
struct Site {
    pointer: String,
    schema_at: String,
}

/// Every object instance of `value`, walked along the spec's schema at `at`.
fn sites(value: &Value, at: &str, pointer: &str, found: &mut Vec<Site>) {
    match value {
        Value::Object(members) => {
            let Some((schema, at)) = object_schema(at) else {
                return;
            };
            found.push(Site {
                pointer: pointer.to_string(),
                schema_at: at.clone(),
            });
            for (name, member) in members {
                if schema["properties"].get(name).is_some() {
                    let member_at = format!("{at}/properties/{name}");
                    sites(member, &member_at, &format!("{pointer}/{name}"), found);
                }
            }
        }
        Value::Array(items) => {
            if let Some(items_at) = items_schema(at) {
                for (i, item) in items.iter().enumerate() {
                    sites(item, &items_at, &format!("{pointer}/{i}"), found);
                }
            }
        }
        _ => {}
    }
}

/// Every object schema reachable from the job document's, by its location.
fn reachable_objects(at: &str, seen: &mut BTreeSet<String>) {
    let (node, at) = resolve(at.to_string());
    if node.get("properties").is_some() {
        if !seen.insert(at.clone()) {
            return;
        }
        for (name, _) in node["properties"].as_object().into_iter().flatten() {
            reachable_objects(&format!("{at}/properties/{name}"), seen);
        }
    }
    if node.get("items").is_some() {
        reachable_objects(&format!("{at}/items"), seen);
    }
    for (_, branch_at) in branches(node, &at) {
        reachable_objects(&branch_at, seen);
    }
}

const JOB_SCHEMA: &str = "/components/schemas/JobDocument";

/// Valid jobs that between them hold every object and form the spec declares.
fn jobs() -> Vec<Value> {
    let example = common::example();
    let mut other = example.clone();
    other["body"] = json!({
        "mass": 5.0,
        "barycenter": [0.0, 0.0, 0.36],
        "second_moment": [[0.72, 0, 0], [0, 0.125, 0], [0, 0, 1.62]]
    });
    other["keys"][2]["rotation"] = json!({"axis": [0, 0, 1], "degrees": 60});
    other["discretization"] = json!({"max_step": 0.05});
    other["samples"] = json!({"times": [0.0, 0.5, 2.5]});
    other["output"] = json!({"format": "gltf", "plot_point": 1, "gltf": {"time": "absolute", "interpolation": "cubicspline", "tolerance": 1e-3}});
    let mut rate = example.clone();
    rate["samples"] = json!({"rate": 10});
    let mut stream = example.clone();
    stream["key_stream"] = json!({
        "format": "tum",
        "text": "# t tx ty tz qx qy qz qw\n0.5 0.5 0 0 0 0 0.38 0.925\n2.0 1.6 0.8 0 0 0 0.5 0.866",
        "weight": 20
    });
    stream["fit"] = json!({"loss": "huber", "scale": 0.1});
    let mut obstacles = example.clone();
    obstacles["body"]["radius"] = json!(0.05);
    obstacles["obstacles"] = json!([
        {"sphere": {"center": [50, 50, 50], "radius": 1}},
        {"box": {"center": [-50, 0, 0], "half_extents": [1, 2, 3], "rotation": {"axis": [0, 0, 1], "angle": 0.3}}},
        {"half_space": {"point": [0, 0, -50], "normal": [0, 0, 1]}}
    ]);
    obstacles["output"] = json!({"sample_clearance": true});
    vec![example, other, rate, stream, obstacles]
}

/// Every object of every job here: the job and the object's site.
fn every_site() -> Vec<(Value, Site)> {
    let mut all = Vec::new();
    for job in jobs() {
        let mut found = Vec::new();
        sites(&job, JOB_SCHEMA, "", &mut found);
        all.extend(found.into_iter().map(|site| (job.clone(), site)));
    }
    all
}

/// `job` with the member `name` of the object at `site` left out.
fn without_member(job: &Value, site: &Site, name: &str) -> Value {
    let mut job = job.clone();
    job.pointer_mut(&site.pointer)
        .and_then(Value::as_object_mut)
        .expect("an object")
        .remove(name);
    job
}

fn parse(job: &Value) -> Result<ValidJob, ProblemDetails> {
    parse_job(job.to_string().as_bytes(), &Limits::default())
}

fn pointers(job: &Value) -> Vec<String> {
    match parse(job) {
        Ok(_) => panic!("accepted: {job}"),
        Err(problem) => {
            assert_eq!(problem.status, 422, "{job}: {problem:#?}");
            problem.errors.into_iter().map(|e| e.pointer).collect()
        }
    }
}

/// Values of none of the JSON types `allowed`, one of each other type
/// (never null, which a client may mean as absent).
fn wrong_values(allowed: &BTreeSet<String>) -> Vec<Value> {
    let candidates = [
        ("string", json!("a string")),
        ("boolean", json!(true)),
        ("object", json!({"a": 1})),
        ("array", json!([1, 2])),
        ("integer", json!(3)),
        ("number", json!(1.5)),
    ];
    let wrong: Vec<Value> = candidates
        .into_iter()
        .filter(|(name, _)| match *name {
            // An integer is a number.
            "integer" => !allowed.contains("integer") && !allowed.contains("number"),
            other => !allowed.contains(other),
        })
        .map(|(_, value)| value)
        .collect();
    assert!(!wrong.is_empty(), "every type is allowed: {allowed:?}");
    wrong
}

fn pointer_segment(name: &str) -> String {
    name.replace('~', "~0").replace('/', "~1")
}

#[test]
fn the_jobs_used_here_are_valid_and_reach_every_object_schema_of_a_job() {
    let mut reachable = BTreeSet::new();
    reachable_objects(JOB_SCHEMA, &mut reachable);
    let mut visited = BTreeSet::new();
    for job in jobs() {
        parse(&job).unwrap_or_else(|problem| panic!("{problem:#?}"));
        let mut found = Vec::new();
        sites(&job, JOB_SCHEMA, "", &mut found);
        visited.extend(found.into_iter().map(|s| s.schema_at));
    }
    let missed: Vec<&String> = reachable.difference(&visited).collect();
    assert!(missed.is_empty(), "no job here holds {missed:?}");
    // The job, its body, keys, rotations and the five optional objects.
    assert!(reachable.len() >= 9, "{reachable:?}");
}

#[test]
fn an_unknown_member_of_any_object_is_refused_at_its_pointer() {
    for (job, site) in every_site() {
        let mut bad = job.clone();
        bad.pointer_mut(&site.pointer).unwrap()["not_a_member"] = json!(1);
        let expected = format!("{}/not_a_member", site.pointer);
        assert_eq!(pointers(&bad), [expected], "{}", site.schema_at);
    }
}

#[test]
fn a_member_of_a_type_the_spec_does_not_allow_is_refused_at_its_pointer() {
    let mut checked = 0;
    for (job, site) in every_site() {
        let object = job.pointer(&site.pointer).unwrap().as_object().unwrap();
        for (name, member) in object {
            let member_at = format!("{}/properties/{name}", site.schema_at);
            let allowed = types(&member_at);
            assert!(!allowed.is_empty(), "{member_at} declares no type");
            let pointer = format!("{}/{}", site.pointer, pointer_segment(name));
            for wrong in wrong_values(&allowed) {
                let mut bad = job.clone();
                bad.pointer_mut(&site.pointer).unwrap()[name] = wrong.clone();
                assert_eq!(
                    pointers(&bad),
                    std::slice::from_ref(&pointer),
                    "{member_at}: {wrong}"
                );
                checked += 1;
            }
            // And the first item of an array member.
            if let (Some(items_at), Some(_)) = (items_schema(&member_at), member.get(0)) {
                for wrong in wrong_values(&types(&items_at)) {
                    let mut bad = job.clone();
                    *bad.pointer_mut(&format!("{pointer}/0")).unwrap() = wrong.clone();
                    let at = format!("{pointer}/0");
                    assert_eq!(pointers(&bad), [at], "{items_at}: {wrong}");
                    checked += 1;
                }
            }
        }
    }
    assert!(checked >= 100, "only {checked} wrong types");
}

#[test]
fn a_missing_required_member_is_refused_at_its_pointer() {
    let mut checked = 0;
    for (job, site) in every_site() {
        let (schema, _) = resolve(site.schema_at.clone());
        let instance = job.pointer(&site.pointer).unwrap();
        for (name, of_form) in required_members(schema, instance) {
            let bad = without_member(&job, &site, &name);
            let member = format!("{}/{name}", site.pointer);
            let refused = pointers(&bad);
            // A member of a form (a quaternion's w, a mass distribution's
            // mass) leaves a rotation or body of no complete form: that
            // is refused at the object, naming the member.
            let ok = refused == [member.clone()] || of_form && refused == [site.pointer.clone()];
            assert!(ok, "{member}: refused at {refused:?}");
            // null is no more a required member than nothing is.
            let mut null = job.clone();
            null.pointer_mut(&site.pointer).unwrap()[&name] = Value::Null;
            assert_eq!(pointers(&null), refused, "{member}: null");
            checked += 1;
        }
    }
    assert!(checked >= 10, "only {checked} required members");
}

#[test]
fn null_for_an_optional_member_is_that_member_left_out() {
    let mut checked = 0;
    for (job, site) in every_site() {
        let (schema, at) = resolve(site.schema_at.clone());
        let instance = job.pointer(&site.pointer).unwrap();
        let required: Vec<String> = required_members(schema, instance)
            .into_iter()
            .map(|(name, _)| name)
            .collect();
        for (name, _) in schema["properties"].as_object().unwrap() {
            if required.contains(name) {
                continue;
            }
            let member_at = format!("{at}/properties/{name}");
            assert!(
                types(&member_at).contains("null"),
                "{member_at} is optional but the spec does not allow null"
            );
            let mut null = job.clone();
            null.pointer_mut(&site.pointer).unwrap()[name] = Value::Null;
            let absent = without_member(&job, &site, name);
            let time_limit = site.pointer == "/solver" && name == "time_limit_ms";
            match (parse(&null), parse(&absent)) {
                (Ok(null), Ok(absent)) if time_limit => {
                    assert_eq!(null.time_limit(), None);
                    assert!(absent.time_limit().is_some());
                }
                (Ok(null), Ok(absent)) => {
                    assert_eq!(null.sample_times(), absent.sample_times(), "{member_at}");
                    assert_eq!(null.nodes(), absent.nodes(), "{member_at}");
                    assert_eq!(
                        format!("{:?}", null.problem()),
                        format!("{:?}", absent.problem()),
                        "{member_at}"
                    );
                }
                (Err(null), Err(absent)) => assert_eq!(null, absent, "{member_at}"),
                (null, absent) => panic!("{member_at}: {null:?} but {absent:?}"),
            }
            checked += 1;
        }
    }
    assert!(checked >= 20, "only {checked} optional members");
}
