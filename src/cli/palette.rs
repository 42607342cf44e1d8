//! `navd palette`: build or load the palette, print it, plot it.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;

use crate::palette::cache::Origin;
use crate::palette::PolicySummary;

/// Arguments of `navd palette`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Write the paper's Fig. 3(a) and 3(b) as SVG into this folder.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    palette: super::PaletteArgs,
}

#[derive(Serialize)]
struct Report<'a> {
    build_seconds: f64,
    cached: bool,
    cache_path: String,
    verified: usize,
    policies: &'a [PolicySummary],
}

/// Run `navd palette`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (palette, build_seconds, origin, path) = args.palette.load_with_origin()?;
    let rows = palette.summaries();
    let report = Report {
        build_seconds,
        cached: matches!(origin, Origin::Loaded),
        cache_path: path.display().to_string(),
        verified: rows.iter().filter(|r| r.verified).count(),
        policies: &rows,
    };
    let out = &mut super::stdout();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        print_table(out, &report)?;
    }
    if let Some(dir) = args.plot {
        let files = crate::plot::palette_figures(&palette, &dir)
            .with_context(|| format!("plotting into {}", dir.display()))?;
        for f in files {
            eprintln!("navd: wrote {}", f.display());
        }
    }
    Ok(())
}

fn print_table(out: &mut impl Write, r: &Report) -> std::io::Result<()> {
    writeln!(
        out,
        "palette: {} policies, {} verified, built in {:.2} s{} ({})",
        r.policies.len(),
        r.verified,
        r.build_seconds,
        if r.cached { ", loaded from cache" } else { "" },
        r.cache_path
    )?;
    writeln!(
        out,
        "{:<18} {:<8} {:>5} {:>5} {:>6} {:>13} {:>13} {:>6} {:>7} {:>6} {:>6} {:>6}  verified",
        "policy", "kind", "dx", "dy", "T s", "v0", "v1", "lean°", "τ N m", "S m", "D' m", "cl°"
    )?;
    for p in r.policies {
        let kind = match p.kind {
            crate::primitive::PrimitiveKind::Trim => "trim",
            crate::primitive::PrimitiveKind::Maneuver => "maneuver",
        };
        writeln!(
            out,
            "{:<18} {:<8} {:>5.2} {:>5.2} {:>6.2} {:>13} {:>13} {:>6.2} {:>7.2} {:>6.3} {:>6.3} {:>6.2}  {} ({}){}",
            p.name,
            kind,
            p.dx,
            p.dy,
            p.duration_s,
            format!("[{:.2},{:.2}]", p.start_velocity[0], p.start_velocity[1]),
            format!("[{:.2},{:.2}]", p.end_velocity[0], p.end_velocity[1]),
            p.max_lean_deg,
            p.max_torque_nm,
            p.start_pos_radius_m,
            p.outer_pos_radius_m,
            p.closed_loop_lean_deg,
            if p.verified { "yes" } else { "NO" },
            p.verified_samples,
            p.reason.as_deref().map(|r| format!(" — {r}")).unwrap_or_default()
        )?;
    }
    Ok(())
}
