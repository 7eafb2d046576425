//! The `gemini-mock` binary: prints its URL on the first stdout line and serves the scenario
//! chosen on the command line.

use std::{
    io::{BufRead, BufReader},
    process::{Child, Command, Stdio},
};

use base64::Engine;
use serde_json::{Value, json};

struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(scenario: &str) -> (Running, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_gemini-mock"))
        .args(["--listen", "127.0.0.1:0", "--scenario", scenario, "--api-key", "bin-key"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("binary starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().to_string();
    assert!(url.starts_with("http://127.0.0.1:"), "first line {url:?}");
    (Running(child), url)
}

fn request() -> Value {
    let img = image::GrayImage::from_fn(64, 64, |x, y| {
        image::Luma([if (x / 8 + y / 8) % 2 == 0 { 20 } else { 230 }])
    });
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
    json!({ "contents": [{ "role": "user", "parts": [
        { "inlineData": { "mimeType": "image/png", "data": base64::engine::general_purpose::STANDARD.encode(png) } },
        { "text": "Make a line sketch" } ] }],
        "generationConfig": { "responseModalities": ["IMAGE"], "imageConfig": { "aspectRatio": "1:1" } } })
}

#[tokio::test]
async fn binary_serves_images_and_scenarios() {
    let (_mock, url) = start("image");
    let http = reqwest::Client::new();
    let endpoint = format!("{url}/v1beta/models/gemini-2.5-flash-image:generateContent");
    let r = http
        .post(&endpoint)
        .header("x-goog-api-key", "bin-key")
        .json(&request())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    let data = v["candidates"][0]["content"]["parts"][0]["inlineData"]["data"].as_str().unwrap();
    let png = base64::engine::general_purpose::STANDARD.decode(data).unwrap();
    let img = image::load_from_memory(&png).unwrap();
    assert_eq!((img.width(), img.height()), (1024, 1024));

    let r = http
        .post(&endpoint)
        .header("x-goog-api-key", "other")
        .json(&request())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);

    let (_mock2, url2) = start("quota-day");
    let endpoint2 = format!("{url2}/v1beta/models/gemini-2.5-flash-image:generateContent");
    let r = http
        .post(&endpoint2)
        .header("x-goog-api-key", "bin-key")
        .json(&request())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 429);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["error"]["status"], "RESOURCE_EXHAUSTED");
}

#[test]
fn unknown_scenario_fails_with_a_message() {
    let out = Command::new(env!("CARGO_BIN_EXE_gemini-mock"))
        .args(["--scenario", "banana"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown scenario"));
}
