//! Runs an extractor on PNG files (e.g. from `uvs frames`) and prints, per
//! image, the features found (points with their sigma, lines) or the reason
//! they were not, and the full extraction report as JSON with `--json`. The
//! triangle-tip extractor by default, the block extractor with `--blocks`.
//! Run with
//! `cargo run --release -p uvs-vision --example inspect -- [--json] [--blocks] FRAME.png...`.

use uvs_vision::{BlockExtractor, FeatureExtractor, TriangleTipExtractor};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json = args.iter().any(|a| a == "--json");
    let blocks = args.iter().any(|a| a == "--blocks");
    for arg in args.iter().filter(|a| !a.starts_with("--")) {
        let image = image::open(arg)?.to_luma8();
        let mut triangles = TriangleTipExtractor::default();
        let mut block_extractor = BlockExtractor::default();
        let extractor: &mut dyn FeatureExtractor = if blocks {
            &mut block_extractor
        } else {
            &mut triangles
        };
        match extractor.extract(&image) {
            Ok(obs) => {
                let points = obs.points.iter().map(|p| {
                    let sigma = p.sigma_px.map_or(String::new(), |[sx, sy]| {
                        format!(" sigma ({sx:.2}, {sy:.2})")
                    });
                    format!(
                        "{} ({:.2}, {:.2}){sigma}",
                        p.name, p.position.x, p.position.y
                    )
                });
                let lines = obs.lines.iter().map(|l| {
                    format!(
                        "{} ({:.1}, {:.1})-({:.1}, {:.1})",
                        l.name, l.start.x, l.start.y, l.end.x, l.end.y
                    )
                });
                let all: Vec<String> = points.chain(lines).collect();
                println!("{arg}: {}", all.join(", "));
            }
            Err(e) => println!("{arg}: {e}"),
        }
        if json {
            let report = if blocks {
                serde_json::to_string_pretty(&block_extractor.last_report())?
            } else {
                serde_json::to_string_pretty(&triangles.last_report())?
            };
            println!("{report}");
        }
    }
    Ok(())
}
