//! The viewer in a real browser: Debian's headless Chromium, driven over
//! the DevTools protocol, against the real server on a loopback port.
//!
//! Jobs are submitted over real HTTP (and once from the page's own editor);
//! the page at `/?job={id}` must reach `data-state="ready"`, draw the body
//! at a scrubbed time exactly where the result's sample puts it (its pose,
//! and its feature points where the result's `feature_paths` has them),
//! leave visibly drawn pixels in a screenshot of the 3D view, and log no
//! error to the console. An invalid job shows its error at its pointer.
//!
//! One browser serves every check: its launch is most of the time a check
//! takes. Without Chromium installed (`apt-get install chromium`) the test
//! fails and says so; `.ci/run` installs it.

#[path = "common/busy.rs"]
mod busy;
#[path = "common/server.rs"]
mod server;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use busy::slow_job;
use chromiumoxide::cdp::browser_protocol::browser::{
    SetDownloadBehaviorBehavior, SetDownloadBehaviorParams,
};
use chromiumoxide::cdp::browser_protocol::emulation::SetTouchEmulationEnabledParams;
use chromiumoxide::cdp::browser_protocol::input::{
    DispatchMouseEventParams, DispatchMouseEventType, DispatchTouchEventParams,
    DispatchTouchEventType, MouseButton, TouchPoint,
};
use chromiumoxide::cdp::browser_protocol::log::{EnableParams as LogEnable, EventEntryAdded};
use chromiumoxide::cdp::browser_protocol::page::{CaptureScreenshotFormat, Viewport};
use chromiumoxide::cdp::js_protocol::runtime::{
    ConsoleApiCalledType, EnableParams as RuntimeEnable, EventConsoleApiCalled,
    EventExceptionThrown,
};
use chromiumoxide::handler::viewport::Viewport as BrowserViewport;
use chromiumoxide::page::ScreenshotParams;
use chromiumoxide::{Browser, BrowserConfig, Page};
use futures::StreamExt;
use motion_design::service::Config;
use motion_design::service::config::Secret;
use serde_json::{Value, json};
use server::{TestApp, spawn_app};

const CHROMIUM: &str = "/usr/bin/chromium";
const WIDTH: u32 = 1400;
const HEIGHT: u32 = 1000;

// ---------------------------------------------------------------- jobs

/// A small open job: issue 2's example on a coarse grid, with the feature
/// paths the drawn points are checked against.
fn open_job() -> Value {
    let mut job: Value =
        serde_json::from_str(include_str!("../examples/issue-example.json")).unwrap();
    job["discretization"] = json!({"steps_per_interval": 8});
    job["samples"] = json!({"count": 21});
    job["output"] = json!({"feature_paths": true, "plot_point": 3});
    job
}

/// A small closed job: Fig. 1's E2 motion on a coarse grid.
fn closed_job() -> Value {
    let mut job: Value = serde_json::from_str(include_str!("../examples/fig1-e2.json")).unwrap();
    job["discretization"] = json!({"steps_per_interval": 8});
    job["samples"] = json!({"count": 41});
    job["output"] = json!({"feature_paths": true});
    job
}

/// Submits `job` over HTTP and waits for it to succeed; its id and result.
async fn solve(app: &TestApp, job: &Value) -> (String, Value) {
    let answer = app
        .client
        .post(app.url("/v1/jobs"))
        .json(job)
        .send()
        .await
        .expect("the server answers");
    assert_eq!(answer.status(), 202);
    let id = answer.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let result = wait_for_result(app, &id).await;
    (id, result)
}

async fn wait_for_result(app: &TestApp, id: &str) -> Value {
    let started = Instant::now();
    loop {
        let view: Value = app
            .client
            .get(app.url(&format!("/v1/jobs/{id}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        match view["status"].as_str() {
            Some("queued" | "running") => {}
            Some("succeeded") => break,
            _ => panic!("job {id} did not succeed: {view}"),
        }
        assert!(started.elapsed() < Duration::from_secs(30), "{view}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let answer = app
        .client
        .get(app.url(&format!("/v1/jobs/{id}/result")))
        .header("accept", "application/json")
        .send()
        .await
        .unwrap();
    assert_eq!(answer.status(), 200);
    answer.json().await.unwrap()
}

// ---------------------------------------------------------------- the browser

/// A page with everything it logs collected: console calls, log entries
/// and uncaught exceptions, each as `source: text`.
struct Tab {
    page: Page,
    logged: Arc<Mutex<Vec<String>>>,
}

async fn launch() -> (Browser, tokio::task::JoinHandle<()>, tempdir::Dir) {
    assert!(
        std::path::Path::new(CHROMIUM).exists(),
        "{CHROMIUM} is missing: apt-get install chromium"
    );
    let profile = tempdir::Dir::new();
    let config = BrowserConfig::builder()
        .chrome_executable(CHROMIUM)
        .no_sandbox()
        .user_data_dir(profile.path())
        .window_size(WIDTH, HEIGHT)
        .viewport(BrowserViewport {
            width: WIDTH,
            height: HEIGHT,
            ..BrowserViewport::default()
        })
        .arg("--disable-gpu")
        .arg("--disable-dev-shm-usage")
        .launch_timeout(Duration::from_secs(60))
        .request_timeout(Duration::from_secs(30))
        .build()
        .expect("a browser configuration");
    let (browser, mut handler) = Browser::launch(config).await.expect("Chromium starts");
    let events = tokio::spawn(async move {
        // The connection's events must be read for any command to complete.
        while let Some(event) = handler.next().await {
            if event.is_err() {
                break;
            }
        }
    });
    (browser, events, profile)
}

async fn open(browser: &Browser, url: &str) -> Tab {
    // A blank page first, so that the listeners hear the viewer from its start.
    let page = browser.new_page("about:blank").await.expect("a page");
    let logged = Arc::new(Mutex::new(Vec::new()));
    let mut console = page
        .event_listener::<EventConsoleApiCalled>()
        .await
        .unwrap();
    let mut entries = page.event_listener::<EventEntryAdded>().await.unwrap();
    let mut exceptions = page.event_listener::<EventExceptionThrown>().await.unwrap();
    page.execute(RuntimeEnable::default()).await.unwrap();
    page.execute(LogEnable::default()).await.unwrap();
    let sink = Arc::clone(&logged);
    tokio::spawn(async move {
        while let Some(call) = console.next().await {
            if matches!(
                call.r#type,
                ConsoleApiCalledType::Error | ConsoleApiCalledType::Assert
            ) {
                let text: Vec<String> = call
                    .args
                    .iter()
                    .map(|a| {
                        a.value
                            .as_ref()
                            .map(Value::to_string)
                            .or_else(|| a.description.clone())
                            .unwrap_or_default()
                    })
                    .collect();
                sink.lock()
                    .unwrap()
                    .push(format!("console: {}", text.join(" ")));
            }
        }
    });
    let sink = Arc::clone(&logged);
    tokio::spawn(async move {
        while let Some(entry) = entries.next().await {
            let level = format!("{:?}", entry.entry.level).to_lowercase();
            if level == "error" {
                sink.lock().unwrap().push(format!(
                    "log ({:?}): {}",
                    entry.entry.source, entry.entry.text
                ));
            }
        }
    });
    let sink = Arc::clone(&logged);
    tokio::spawn(async move {
        while let Some(thrown) = exceptions.next().await {
            let details = &thrown.exception_details;
            let description = details
                .exception
                .as_ref()
                .and_then(|e| e.description.clone())
                .unwrap_or_else(|| details.text.clone());
            sink.lock()
                .unwrap()
                .push(format!("exception: {description}"));
        }
    });
    page.goto(url).await.expect("the page loads");
    Tab { page, logged }
}

impl Tab {
    async fn eval(&self, expression: &str) -> Value {
        self.page
            .evaluate(expression)
            .await
            .unwrap_or_else(|e| panic!("{expression}: {e}"))
            .into_value()
            .unwrap_or(Value::Null)
    }

    /// Waits until `<body data-state>` is one of `states`; returns it.
    async fn wait_state(&self, states: &[&str]) -> String {
        let started = Instant::now();
        loop {
            let state = self.eval("document.body.dataset.state").await;
            if let Some(state) = state.as_str()
                && states.contains(&state)
            {
                return state.to_owned();
            }
            let error = self.eval("document.body.dataset.error ?? ''").await;
            assert!(
                started.elapsed() < Duration::from_secs(30),
                "the page stayed {state} ({error}), not {states:?}; logged {:?}",
                self.logged()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn wait_ready(&self) {
        let state = self.wait_state(&["ready", "error"]).await;
        let error = self.eval("document.body.dataset.error ?? ''").await;
        assert_eq!(state, "ready", "{error}; logged {:?}", self.logged());
    }

    fn logged(&self) -> Vec<String> {
        self.logged.lock().unwrap().clone()
    }

    /// What the viewer drew at time `t`.
    async fn pose_at(&self, t: f64) -> Value {
        // `{:?}` writes the shortest digits that read back as the same f64,
        // as JavaScript reads them too.
        let drawn = self
            .eval(&format!(
                "JSON.stringify(window.motionDesignViewer.poseAt({t:?}))"
            ))
            .await;
        serde_json::from_str(drawn.as_str().expect("a pose")).expect("the pose is JSON")
    }

    /// The distinct colors of the 3D view in a screenshot, and the share of
    /// its pixels that are not its background.
    async fn canvas_pixels(&self) -> (usize, f64) {
        let rect = self
            .eval(
                "(() => { const r = document.getElementById('scene').getBoundingClientRect(); \
                 return [r.x, r.y, r.width, r.height]; })()",
            )
            .await;
        let r: Vec<f64> = serde_json::from_value(rect).unwrap();
        assert!(r[2] > 100.0 && r[3] > 100.0, "the view is {r:?}");
        let png = self
            .page
            .screenshot(
                ScreenshotParams::builder()
                    .format(CaptureScreenshotFormat::Png)
                    // Inside the view's border.
                    .clip(Viewport {
                        x: r[0] + 2.0,
                        y: r[1] + 2.0,
                        width: r[2] - 4.0,
                        height: r[3] - 4.0,
                        scale: 1.0,
                    })
                    .build(),
            )
            .await
            .expect("a screenshot");
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let mut reader = decoder.read_info().expect("a PNG");
        let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut pixels).expect("a frame");
        let channels = info.color_type.samples();
        assert!(channels >= 3, "{:?}", info.color_type);
        let pixels = &pixels[..info.buffer_size()];
        let mut colors = std::collections::HashSet::new();
        let mut drawn = 0usize;
        let total = pixels.len() / channels;
        for pixel in pixels.chunks_exact(channels) {
            let rgb = [pixel[0], pixel[1], pixel[2]];
            colors.insert(rgb);
            // The view's background is #fbfbfd.
            if rgb
                .iter()
                .zip([0xfb, 0xfb, 0xfd])
                .any(|(a, b)| a.abs_diff(b) > 8)
            {
                drawn += 1;
            }
        }
        (colors.len(), drawn as f64 / total as f64)
    }
}

// ---------------------------------------------------------------- checks

fn number(value: &Value) -> f64 {
    value
        .as_f64()
        .unwrap_or_else(|| panic!("{value} is not a number"))
}

fn assert_close(what: &str, drawn: f64, expected: f64) {
    assert!(
        (drawn - expected).abs() <= 1e-9 * (1.0 + expected.abs()),
        "{what}: drawn {drawn}, the result has {expected}"
    );
}

/// The pose drawn at sample `i`'s time (plus `shift`, a whole number of
/// periods for a closed motion) is that sample's, and every drawn feature
/// point is where the result's `feature_paths` puts it.
async fn assert_drawn_as_sampled(tab: &Tab, result: &Value, i: usize, shift: f64) {
    let sample = &result["samples"][i];
    let t = number(&sample["time"]) + shift;
    let drawn = tab.pose_at(t).await;
    let at = format!("sample {i} (t = {t})");
    // q and -q are one rotation: compare in the sample's hemisphere.
    let q = &sample["rotation"];
    let d = &drawn["rotation"];
    let dot: f64 = ["w", "x", "y", "z"]
        .iter()
        .map(|c| number(&q[c]) * number(&d[c]))
        .sum();
    let sign = dot.signum();
    for c in ["w", "x", "y", "z"] {
        assert_close(
            &format!("{at} rotation {c}"),
            sign * number(&d[c]),
            number(&q[c]),
        );
    }
    for k in 0..3 {
        assert_close(
            &format!("{at} translation {k}"),
            number(&drawn["translation"][k]),
            number(&sample["translation"][k]),
        );
    }
    let paths = result["feature_paths"].as_array().expect("feature paths");
    let points = drawn["points"].as_array().expect("drawn points");
    assert_eq!(points.len(), paths.len(), "{at}: one drawn point per path");
    for (j, path) in paths.iter().enumerate() {
        for k in 0..3 {
            assert_close(
                &format!("{at} point {j} axis {k}"),
                number(&points[j][k]),
                number(&path[i][k]),
            );
        }
    }
}

/// The job opened at `/?job={id}` is drawn at its samples, visibly, silently.
async fn check_opened_job(browser: &Browser, app: &TestApp, id: &str, result: &Value) -> Tab {
    let tab = open(browser, &app.url(&format!("/?job={id}"))).await;
    tab.wait_ready().await;
    let count = result["samples"].as_array().unwrap().len();
    for i in [0, 1, count / 2, count - 2, count - 1] {
        assert_drawn_as_sampled(&tab, result, i, 0.0).await;
    }
    // Between two samples the body is drawn between them, not at either.
    let (t0, t1) = (
        number(&result["samples"][3]["time"]),
        number(&result["samples"][4]["time"]),
    );
    let between = tab.pose_at(0.5 * (t0 + t1)).await;
    let x = number(&between["translation"][0]);
    let (x0, x1) = (
        number(&result["samples"][3]["translation"][0]),
        number(&result["samples"][4]["translation"][0]),
    );
    let h = (x1 - x0).abs();
    assert!(
        x > x0.min(x1) - h && x < x0.max(x1) + h && (x - x0).abs() > 1e-6 * h,
        "between {x0} and {x1}: {x}"
    );
    check_keyboard_and_labels(&tab, result).await;
    check_pointer(&tab).await;
    let (colors, share) = tab.canvas_pixels().await;
    assert!(
        colors >= 30 && share >= 0.01,
        "the view looks blank: {colors} colors, {share} drawn"
    );
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_draws_the_motion_the_result_samples() {
    let app = spawn_app().await;
    let (browser, events, _profile) = launch().await;

    // An open job, opened by its link.
    let (open_id, open_result) = solve(&app, &open_job()).await;
    let tab = check_opened_job(&browser, &app, &open_id, &open_result).await;
    // Its documents are offered for download.
    let offered = tab
        .eval(
            "[...document.querySelectorAll('#downloads button')].map(b => b.dataset.kind).join(' ')",
        )
        .await;
    assert_eq!(offered, "json gltf svg");
    check_downloads(&browser, &tab, &open_id, &open_result).await;
    let status = tab
        .eval("document.getElementById('status').textContent")
        .await;
    assert!(status.as_str().unwrap().contains(&open_id), "{status}");
    // The checks can fail: a view painted over reads blank, and an error
    // logged or thrown by the page is heard.
    tab.eval(
        "(() => { const c = document.getElementById('scene'); const g = c.getContext('2d'); \
         g.setTransform(1, 0, 0, 1, 0, 0); g.fillStyle = '#fbfbfd'; \
         g.fillRect(0, 0, c.width, c.height); return true; })()",
    )
    .await;
    let (colors, share) = tab.canvas_pixels().await;
    assert!(colors < 3 && share == 0.0, "{colors} colors, {share} drawn");
    tab.eval(
        "console.error('probe'); setTimeout(() => { throw new Error('thrown probe'); }); true",
    )
    .await;
    let started = Instant::now();
    while tab.logged().len() < 2 && started.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let logged = tab.logged();
    assert!(
        logged
            .iter()
            .any(|l| l.starts_with("console:") && l.contains("probe"))
            && logged
                .iter()
                .any(|l| l.starts_with("exception:") && l.contains("thrown probe")),
        "{logged:?}"
    );
    tab.page.close().await.unwrap();

    // A closed job: drawn at its samples, and again a period later (looping).
    let (closed_id, closed_result) = solve(&app, &closed_job()).await;
    let tab = check_opened_job(&browser, &app, &closed_id, &closed_result).await;
    let period = number(&closed_job()["period"]);
    assert_eq!(
        tab.eval("document.getElementById('loop').checked").await,
        true
    );
    for i in [2, 20] {
        assert_drawn_as_sampled(&tab, &closed_result, i, period).await;
    }
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab.page.close().await.unwrap();

    // Both at once: the comparison table lists their energies.
    let tab = open(
        &browser,
        &app.url(&format!("/?job={open_id}&job={closed_id}")),
    )
    .await;
    tab.wait_ready().await;
    let rows = tab
        .eval(
            "[...document.querySelectorAll('#energies-body tr')].map(r => \
             [...r.children].map(c => c.textContent))",
        )
        .await;
    let rows = rows.as_array().expect("rows");
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (row, result) in rows.iter().zip([&open_result, &closed_result]) {
        let shown: f64 = row[1].as_str().unwrap().parse().unwrap();
        let objective = number(&result["energy"]["objective"]);
        assert!(
            (shown - objective).abs() <= 1e-4 * objective.abs(),
            "{row:?} vs {objective}"
        );
    }
    // The first job is the one animated.
    assert_drawn_as_sampled(&tab, &open_result, 5, 0.0).await;
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab.page.close().await.unwrap();

    check_editor(&browser, &app).await;
    check_cancel(&browser, &app).await;

    // A link to a job this server never issued: the page says so.
    let unknown = "01900000-0000-7000-8000-000000000000";
    let tab = open(&browser, &app.url(&format!("/?job={unknown}"))).await;
    assert_eq!(tab.wait_state(&["ready", "error"]).await, "error");
    let error = tab.eval("document.body.dataset.error").await;
    assert!(error.as_str().unwrap().contains(unknown), "{error}");
    assert_only_failed_requests(&tab.logged(), "404");
    tab.page.close().await.unwrap();

    check_token(&browser).await;

    drop(browser);
    events.abort();
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

/// With `--api-token` the page itself is served, says that the API wants
/// the token, and starts once it is typed in.
async fn check_token(browser: &Browser) {
    let app = server::spawn_app_with(Config {
        api_token: vec![Secret("viewer-token".to_owned())],
        ..server::test_config()
    })
    .await;
    let tab = open(browser, &app.url("/")).await;
    assert_eq!(tab.wait_state(&["ready", "error"]).await, "error");
    let error = tab.eval("document.body.dataset.error").await;
    assert!(error.as_str().unwrap().contains("API token"), "{error}");
    assert_only_failed_requests(&tab.logged(), "401");
    tab.logged.lock().unwrap().clear();
    tab.eval(
        "const field = document.getElementById('token'); field.value = 'viewer-token'; \
         field.dispatchEvent(new Event('change')); true",
    )
    .await;
    tab.wait_ready().await;
    let options = tab
        .eval("document.getElementById('example').options.length")
        .await;
    assert_eq!(
        options,
        motion_design::export::web::EXAMPLES.len(),
        "the examples are listed"
    );
    let shown = tab.eval("document.getElementById('error').hidden").await;
    assert_eq!(shown, true, "the error is gone");
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab.page.close().await.unwrap();
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

/// The page's own editor: an invalid job shows its error at its pointer;
/// a valid one is solved (`solving`, then `ready`) and drawn as sampled.
async fn check_editor(browser: &Browser, app: &TestApp) {
    let tab = open(browser, &app.url("/")).await;
    tab.wait_ready().await;
    // Watch the states the page goes through from here on.
    tab.eval(
        "window.seenStates = []; new MutationObserver(() => \
         window.seenStates.push(document.body.dataset.state)).observe(document.body, \
         {attributes: true, attributeFilter: ['data-state']}); true",
    )
    .await;
    let set_job = |job: &Value| {
        format!(
            "document.getElementById('job-text').value = {}; \
             document.getElementById('submit').click(); true",
            serde_json::to_string(&serde_json::to_string_pretty(job).unwrap()).unwrap()
        )
    };

    // An example loads into the editor as its file has it.
    let loaded = tab
        .eval(
            "document.getElementById('example').value = 'fig1-tension'; \
             document.getElementById('load-example').click(); \
             new Promise(done => setTimeout(() => \
             done(document.getElementById('job-text').value), 500))",
        )
        .await;
    assert_eq!(loaded, include_str!("../examples/fig1-tension.json"));

    let mut invalid = open_job();
    invalid["keys"][1]["time"] = json!(0.0);
    tab.eval(&set_job(&invalid)).await;
    assert_eq!(tab.wait_state(&["error"]).await, "error");
    let shown = tab
        .eval("document.getElementById('error').textContent")
        .await;
    assert!(
        shown.as_str().unwrap().contains("/keys/1/time"),
        "the error does not name its pointer: {shown}"
    );
    let error = tab.eval("document.body.dataset.error").await;
    assert!(error.as_str().unwrap().contains("/keys/1/time"), "{error}");
    // Its pointer's button selects the offending value in the editor.
    let selected = tab
        .eval(
            "document.querySelector('#error button[data-pointer=\"/keys/1/time\"]').click(); \
             (() => { const t = document.getElementById('job-text'); \
             return t.value.slice(t.selectionStart, t.selectionEnd); })()",
        )
        .await;
    assert_eq!(selected, "0.0");
    // The 422 itself is logged by the browser as a failed request; nothing else.
    assert_only_failed_requests(&tab.logged(), "422");
    tab.logged.lock().unwrap().clear();

    tab.eval(&set_job(&open_job())).await;
    tab.wait_ready().await;
    let search = tab.eval("location.search").await;
    let id = search
        .as_str()
        .and_then(|s| s.strip_prefix("?job="))
        .expect("the page links its job")
        .to_owned();
    let seen = tab.eval("window.seenStates").await;
    assert_eq!(seen, json!(["solving", "error", "solving", "ready"]));
    let error_shown = tab.eval("document.getElementById('error').hidden").await;
    assert_eq!(error_shown, true, "the old error is cleared");
    let result = wait_for_result(app, &id).await;
    assert_drawn_as_sampled(&tab, &result, 7, 0.0).await;
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab.page.close().await.unwrap();
}

/// Space plays and pauses, the arrow keys scrub (real key events, the
/// focus on the 3D view), and every control has a label.
async fn check_keyboard_and_labels(tab: &Tab, result: &Value) {
    let samples = result["samples"].as_array().unwrap();
    let start = number(&samples[0]["time"]);
    let end = number(&samples[samples.len() - 1]["time"]);
    tab.pose_at(start).await;
    let view = tab.page.find_element("#scene").await.expect("the view");
    view.focus().await.unwrap();
    let scrubbed = || async {
        number(
            &tab.eval("Number(document.getElementById('scrub').value)")
                .await,
        )
    };
    view.press_key("ArrowRight").await.unwrap();
    view.press_key("ArrowRight").await.unwrap();
    let t = scrubbed().await;
    assert_close("two arrow steps", t, start + 0.02 * (end - start));
    view.press_key("ArrowLeft").await.unwrap();
    assert_close("one back", scrubbed().await, start + 0.01 * (end - start));
    let playing = || async {
        tab.eval("document.getElementById('play').getAttribute('aria-pressed')")
            .await
    };
    view.press_key(" ").await.unwrap();
    assert_eq!(playing().await, "true");
    // Playing moves the time on.
    let before = scrubbed().await;
    let started = Instant::now();
    while scrubbed().await == before {
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "playing does not move"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    view.press_key(" ").await.unwrap();
    assert_eq!(playing().await, "false");
    let unlabelled = tab
        .eval(
            "[...document.querySelectorAll('input, select, textarea, button, canvas')]\
             .filter(e => !((e.labels && e.labels.length) || e.getAttribute('aria-label') \
             || (e.tagName === 'BUTTON' && e.textContent.trim()))).map(e => e.id || e.outerHTML)",
        )
        .await;
    assert_eq!(unlabelled, json!([]), "controls without a label");
}

/// The page's download buttons save the job's result document, its glTF
/// animation and its picture.
async fn check_downloads(browser: &Browser, tab: &Tab, id: &str, result: &Value) {
    let folder = tempdir::Dir::new();
    browser
        .execute(
            SetDownloadBehaviorParams::builder()
                .behavior(SetDownloadBehaviorBehavior::Allow)
                .download_path(folder.path().to_string_lossy())
                .build()
                .unwrap(),
        )
        .await
        .expect("downloads allowed");
    let mut saved = std::collections::BTreeMap::new();
    for kind in ["json", "gltf", "svg"] {
        tab.eval(&format!(
            "document.querySelector('#downloads button[data-kind=\"{kind}\"]').click(); true"
        ))
        .await;
        let path = folder.path().join(format!("motion-{id}.{kind}"));
        let started = Instant::now();
        // Chromium writes `NAME.crdownload` first and renames it when done.
        while !path.exists() {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "{kind} was not downloaded; logged {:?}",
                tab.logged()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        saved.insert(kind, std::fs::read_to_string(&path).unwrap());
    }
    let json: Value = serde_json::from_str(&saved["json"]).expect("the result is JSON");
    assert_eq!(json["samples"], result["samples"]);
    let gltf: Value = serde_json::from_str(&saved["gltf"]).expect("the glTF is JSON");
    assert_eq!(gltf["asset"]["version"], "2.0");
    assert_eq!(
        gltf["animations"][0]["channels"].as_array().map(Vec::len),
        Some(2),
        "a rotation and a translation channel"
    );
    let svg = saved["svg"].trim();
    assert!(
        svg.contains("<svg") && svg.ends_with("</svg>"),
        "{svg:.200}"
    );
}

async fn camera(tab: &Tab) -> Value {
    tab.eval("window.motionDesignViewer.camera()").await
}

async fn mouse(tab: &Tab, kind: DispatchMouseEventType, x: f64, y: f64, button: MouseButton) {
    let mut event = DispatchMouseEventParams::new(kind.clone(), x, y);
    event.button = Some(button.clone());
    event.buttons = Some(match (&kind, &button) {
        (DispatchMouseEventType::MouseReleased, _) | (_, MouseButton::None) => 0,
        (_, MouseButton::Right) => 2,
        _ => 1,
    });
    event.click_count = Some(1);
    if kind == DispatchMouseEventType::MouseWheel {
        event.delta_x = Some(0.0);
        event.delta_y = Some(-300.0);
    }
    tab.page.execute(event).await.expect("a mouse event");
}

async fn touch(tab: &Tab, kind: DispatchTouchEventType, points: &[(f64, f64)]) {
    let kind_name = format!("{kind:?}");
    let points = points
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            let mut point = TouchPoint::new(x, y);
            point.id = Some(i as f64);
            point
        })
        .collect();
    tab.page
        .execute(DispatchTouchEventParams::new(kind, points))
        .await
        .unwrap_or_else(|e| panic!("a touch event {kind_name}: {e}"));
}

/// The 3D view follows real pointer input: a left drag orbits, a right
/// drag pans, the wheel zooms, and two fingers spreading apart zoom in.
async fn check_pointer(tab: &Tab) {
    let rect: Vec<f64> = serde_json::from_value(
        tab.eval(
            "(() => { const r = document.getElementById('scene').getBoundingClientRect(); \
             return [r.x + r.width / 2, r.y + r.height / 2]; })()",
        )
        .await,
    )
    .unwrap();
    let (x, y) = (rect[0], rect[1]);
    use DispatchMouseEventType::{MouseMoved, MousePressed, MouseReleased, MouseWheel};
    let before = camera(tab).await;
    mouse(tab, MousePressed, x, y, MouseButton::Left).await;
    mouse(tab, MouseMoved, x + 60.0, y + 30.0, MouseButton::Left).await;
    mouse(tab, MouseReleased, x + 60.0, y + 30.0, MouseButton::Left).await;
    let orbited = camera(tab).await;
    assert!(
        number(&orbited["yaw"]) < number(&before["yaw"]),
        "{before} -> {orbited}"
    );
    assert!(
        number(&orbited["pitch"]) > number(&before["pitch"]),
        "{before} -> {orbited}"
    );
    assert_eq!(
        orbited["target"], before["target"],
        "orbiting keeps the target"
    );

    mouse(tab, MousePressed, x, y, MouseButton::Right).await;
    mouse(tab, MouseMoved, x - 40.0, y, MouseButton::Right).await;
    mouse(tab, MouseReleased, x - 40.0, y, MouseButton::Right).await;
    let panned = camera(tab).await;
    assert_ne!(panned["target"], orbited["target"], "a right drag pans");
    assert_eq!(
        panned["yaw"], orbited["yaw"],
        "panning keeps the view's direction"
    );

    mouse(tab, MouseWheel, x, y, MouseButton::None).await;
    let wheeled = camera(tab).await;
    assert!(
        number(&wheeled["distance"]) < number(&panned["distance"]),
        "{wheeled}"
    );

    tab.page
        .execute(SetTouchEmulationEnabledParams::new(true))
        .await
        .expect("touch emulation");
    touch(
        tab,
        DispatchTouchEventType::TouchStart,
        &[(x - 20.0, y), (x + 20.0, y)],
    )
    .await;
    touch(
        tab,
        DispatchTouchEventType::TouchMove,
        &[(x - 80.0, y), (x + 80.0, y)],
    )
    .await;
    // This Chromium refuses a TouchEnd without touch points: the fingers
    // lift where they are.
    touch(
        tab,
        DispatchTouchEventType::TouchEnd,
        &[(x - 80.0, y), (x + 80.0, y)],
    )
    .await;
    let pinched = camera(tab).await;
    let ratio = number(&pinched["distance"]) / number(&wheeled["distance"]);
    assert!(
        (ratio - 0.25).abs() < 0.05,
        "spreading 40 px to 160 px zooms in 4 times: {ratio}"
    );
}

/// Every line logged is the browser's note of a request answered `status`.
fn assert_only_failed_requests(logged: &[String], status: &str) {
    assert!(
        !logged.is_empty()
            && logged
                .iter()
                .all(|line| line.starts_with("log (Network)") && line.contains(status)),
        "{logged:?}"
    );
}

/// A job that runs for many seconds (`busy::slow_job`): its progress is
/// shown live, and the page's Cancel stops it; the page then shows the best
/// motion found so far.
async fn check_cancel(browser: &Browser, app: &TestApp) {
    let tab = open(browser, &app.url("/")).await;
    tab.wait_ready().await;
    let slow = slow_job(30_000);
    tab.eval(&format!(
        "document.getElementById('job-text').value = {}; \
         document.getElementById('submit').click(); true",
        serde_json::to_string(&slow.to_string()).unwrap()
    ))
    .await;
    assert_eq!(tab.wait_state(&["solving"]).await, "solving");
    // Two different iterations reported (or one on each of two grids): the
    // progress is live.
    let started = Instant::now();
    let mut seen = std::collections::BTreeSet::new();
    while seen.len() < 2 {
        let progress = tab
            .eval("document.getElementById('progress').textContent")
            .await;
        let progress = progress.as_str().unwrap_or_default().to_owned();
        // `running: PHASE on N nodes, iteration K, objective X, gradient
        // norm Y`; the setup of a grid has no objective yet.
        if let Some((at, numbers)) = progress
            .strip_prefix("running: ")
            .and_then(|p| p.split_once(", objective "))
        {
            assert!(at.contains("iteration ") && numbers.contains("gradient norm"));
            seen.insert(at.to_owned());
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no live progress: {progress:?}, seen {seen:?}"
        );
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    let cancellable = tab
        .eval("!document.getElementById('cancel').disabled")
        .await;
    assert_eq!(cancellable, true);
    tab.eval("document.getElementById('cancel').click(); true")
        .await;
    tab.wait_ready().await;
    let status = tab
        .eval("document.getElementById('status').textContent")
        .await;
    assert!(status.as_str().unwrap().contains("cancelled"), "{status}");
    let drawn = tab
        .eval("window.motionDesignViewer.poseAt(0.5) !== null")
        .await;
    assert_eq!(drawn, true, "the best motion so far is drawn");
    assert_eq!(tab.logged(), Vec::<String>::new(), "the console has errors");
    tab.page.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_and_its_files_are_served_with_their_types_and_policy() {
    let app = spawn_app().await;
    let get = |path: &str| app.client.get(app.url(path)).send();
    for (path, media) in [
        ("/", "text/html; charset=utf-8"),
        ("/web/main.js", "text/javascript; charset=utf-8"),
        ("/web/viewer.css", "text/css; charset=utf-8"),
    ] {
        let answer = get(path).await.unwrap();
        assert_eq!(answer.status(), 200, "{path}");
        let header = |name: &str| answer.headers()[name].to_str().unwrap().to_owned();
        assert_eq!(header("content-type"), media, "{path}");
        assert_eq!(header("x-content-type-options"), "nosniff");
        let policy = header("content-security-policy");
        for directive in [
            "default-src 'none'",
            "script-src 'self'",
            "connect-src 'self'",
        ] {
            assert!(policy.contains(directive), "{path}: {policy}");
        }
        assert!(
            !policy.contains("http") && !policy.contains('*'),
            "{policy}"
        );
        let text = answer.text().await.unwrap();
        // Nothing is fetched from another origin.
        assert!(
            !text.contains("http://") && !text.contains("https://"),
            "{path}"
        );
    }

    // The examples are the repository's files.
    let list: Value = get("/v1/examples").await.unwrap().json().await.unwrap();
    let names: Vec<&str> = list["examples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    assert!(names.contains(&"fig1-e1") && names.contains(&"fig1-tension"));
    for entry in list["examples"].as_array().unwrap() {
        let name = entry["name"].as_str().unwrap();
        let answer = get(entry["href"].as_str().unwrap()).await.unwrap();
        assert_eq!(answer.headers()["content-type"], "application/json");
        let file = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("examples/{name}.json")),
        )
        .unwrap();
        assert_eq!(answer.text().await.unwrap(), file, "{name}");
    }

    // Unknown names are 404 problems that name them.
    for (path, kind) in [
        ("/web/nothing.js", "asset-not-found"),
        ("/web/..%2FCargo.toml", "asset-not-found"),
        ("/v1/examples/nothing", "example-not-found"),
        ("/v1/examples/..%2Fexamples%2Ffig1-e1", "example-not-found"),
    ] {
        let answer = get(path).await.unwrap();
        assert_eq!(answer.status(), 404, "{path}");
        assert_eq!(answer.headers()["content-type"], "application/problem+json");
        let problem: Value = answer.json().await.unwrap();
        assert_eq!(problem["type"], format!("urn:motion-design:problem:{kind}"));
    }

    // A job's scene: its body and keys as the job has them.
    let (id, _) = solve(&app, &open_job()).await;
    let scene: Value = get(&format!("/v1/jobs/{id}/scene"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    // The job's points, read as numbers (the job writes some as integers).
    let points: Vec<[f64; 3]> =
        serde_json::from_value(open_job()["body"]["points"].clone()).unwrap();
    assert_eq!(scene["points"], json!(points));
    // Key 1's rotation matrix is a quarter turn about z.
    let half = std::f64::consts::FRAC_1_SQRT_2;
    for (c, expected) in [("w", half), ("x", 0.0), ("y", 0.0), ("z", half)] {
        assert_close(c, number(&scene["keys"][1]["rotation"][c]), expected);
    }
    assert_eq!(scene["weights"], json!([1.0, 1.0, 1.0, 2.0]));
    assert_eq!(scene["plot_point"], 3);
    assert_eq!(scene["closed"], false);
    assert_eq!(scene["period"], Value::Null);
    assert_eq!(scene["keys"].as_array().unwrap().len(), 3);
    assert_eq!(scene["keys"][2]["weight"], 50.0);
    assert_eq!(scene["keys"][1]["translation"], json!([1.0, 0.0, 0.0]));
    let unknown = get("/v1/jobs/01900000-0000-7000-8000-000000000000/scene")
        .await
        .unwrap();
    assert_eq!(unknown.status(), 404);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

/// A browser profile directory of its own, removed afterwards, so that runs
/// in parallel do not share one.
mod tempdir {
    pub struct Dir(std::path::PathBuf);

    impl Dir {
        pub fn new() -> Dir {
            use std::sync::atomic::{AtomicUsize, Ordering};
            static NEXT: AtomicUsize = AtomicUsize::new(0);
            let path = std::env::temp_dir().join(format!(
                "motion-design-viewer-{}-{}",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&path).expect("a profile directory");
            Dir(path)
        }

        pub fn path(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}
