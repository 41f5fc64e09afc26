//! Runs the triangle-tip extractor on PNG files (e.g. from `uvs frames`) and
//! prints, per image, the tips or the reason they were not found, and the
//! full extraction report as JSON with `--json`. Run with
//! `cargo run --release -p uvs-vision --example inspect -- [--json] FRAME.png...`.

use uvs_vision::{FeatureExtractor, TriangleTipExtractor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut json = false;
    for arg in std::env::args().skip(1) {
        if arg == "--json" {
            json = true;
            continue;
        }
        let image = image::open(&arg)?.to_luma8();
        let mut extractor = TriangleTipExtractor::default();
        match extractor.extract(&image) {
            Ok(obs) => {
                let tips: Vec<String> = obs
                    .points
                    .iter()
                    .map(|p| {
                        let sigma = p.sigma_px.map_or(String::new(), |[sx, sy]| {
                            format!(" sigma ({sx:.2}, {sy:.2})")
                        });
                        format!(
                            "{} ({:.2}, {:.2}){sigma}",
                            p.name, p.position.x, p.position.y
                        )
                    })
                    .collect();
                println!("{arg}: {}", tips.join(", "));
            }
            Err(e) => println!("{arg}: {e}"),
        }
        if json {
            println!(
                "{}",
                serde_json::to_string_pretty(&extractor.last_report())?
            );
        }
    }
    Ok(())
}
