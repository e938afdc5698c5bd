//! The commonrep command line: parses arguments (`flags`), calls the library crates and prints
//! their results.

mod flags;

use std::path::Path;

use anyhow::{bail, Context, Result};
use clap::Parser;

use commonrep_data::image_io::{colorize_depth, overlay_depth, save_depth_png16, save_rgb};
use commonrep_data::synth::generate;
use commonrep_data::{project_frame, DepthRange, NetworkView, Sequence};
use commonrep_eval::evaluation::command::evaluate_run;
use commonrep_eval::localization::command::localize_run;
use commonrep_train::data::open_source;
use commonrep_train::inference::Run;
use commonrep_train::{train, TrainConfig, TrainOptions};

use flags::{data_error, eval_error, Cli, Command, DataArgs};

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Info(args) => info(&args),
        Command::Project(args) => project(&args),
        Command::Synth(args) => synth(&args),
        Command::Train(args) => train_command(&args),
        Command::Infer(args) => infer(&args),
        Command::Bench(args) => bench(&args),
        Command::Eval(args) => eval(&args),
        Command::Localize(args) => localize(&args),
        Command::Descriptors(args) => descriptors(&args),
    }
}

fn load(args: &DataArgs) -> Result<Sequence> {
    let (Some(source), Some(path)) = (
        args.source.run_source(args.camera, false),
        args.source.path(),
    ) else {
        bail!("give one of --kitti-raw, --kitti-odometry, --manifest");
    };
    open_source(&source).with_context(|| format!("loading the data set {}", path.display()))
}

fn info(args: &DataArgs) -> Result<()> {
    let seq = load(args)?;
    println!("{seq}");
    let clouds = seq
        .load_clouds(0)
        .context("reading the first frame's point clouds")?;
    for (mount, cloud) in seq.lidars.iter().zip(&clouds) {
        println!("lidar {}: points in frame 0: {}", mount.name, cloud.len());
    }
    Ok(())
}

/// Fails before any work when a file could not be written for want of its folder.
fn check_output_dir(path: &Path) -> Result<()> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(dir) if !dir.is_dir() => bail!(
            "{}: output folder {} does not exist",
            path.display(),
            dir.display()
        ),
        _ => Ok(()),
    }
}

fn project(args: &flags::ProjectArgs) -> Result<()> {
    for path in std::iter::once(&args.out)
        .chain(&args.overlay)
        .chain(&args.colour)
    {
        check_output_dir(path)?;
    }
    let range = DepthRange::new(args.min_depth, args.max_depth)?;
    let seq = load(&args.data)?;
    let view = NetworkView::new(
        &seq.camera,
        args.undistort,
        args.size.width,
        args.size.height,
    )?;
    let frame = project_frame(&seq, args.frame, &view, &range, args.densify)
        .with_context(|| format!("projecting frame {}", args.frame))?;
    let overlay = match &args.overlay {
        Some(_) => {
            let image = seq
                .load_image(args.frame)
                .with_context(|| format!("reading the image of frame {}", args.frame))?;
            Some(overlay_depth(
                &view.image(&image)?,
                &frame.depth,
                range.max_depth,
            )?)
        }
        None => None,
    };
    save_depth_png16(&args.out, &frame.depth)?;
    if let (Some(path), Some(img)) = (&args.overlay, &overlay) {
        save_rgb(path, img)?;
    }
    if let Some(path) = &args.colour {
        save_rgb(path, &colorize_depth(&frame.depth, range.max_depth))?;
    }
    println!("intrinsics at {}: {}", args.size, view.camera);
    println!("{frame}");
    for p in std::iter::once(&args.out)
        .chain(&args.overlay)
        .chain(&args.colour)
    {
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn synth(args: &flags::SynthArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let summary = generate(&args.out, &args.config())
        .map_err(data_error)
        .with_context(|| format!("generating into {}", args.out.display()))?;
    let secs = start.elapsed().as_secs_f64();
    let frames = summary.frames * summary.drives.len();
    println!(
        "wrote {summary}\nin {secs:.1} s ({:.1} frames/s)",
        frames as f64 / secs
    );
    Ok(())
}

fn load_config(path: &Path, overrides: &[String]) -> Result<TrainConfig> {
    TrainConfig::load(path, overrides).with_context(|| format!("reading config {}", path.display()))
}

fn train_command(args: &flags::TrainArgs) -> Result<()> {
    let mut overrides = args.overrides.clone();
    if let Some(out) = &args.out {
        // A TOML string literal, so that any path survives `--set` parsing.
        let path = toml::Value::String(out.display().to_string());
        overrides.push(format!("training.output_dir={path}"));
    }
    let config = load_config(&args.config, &overrides)?;
    let run_dir = config.training.output_dir.clone();
    let options = TrainOptions {
        backend: args.backend,
        resume: args.resume,
        progress: true,
    };
    let summary = train(&config, &run_dir, &options)
        .with_context(|| format!("training into {}", run_dir.display()))?;
    println!("{summary}");
    Ok(())
}

fn infer(args: &flags::InferArgs) -> Result<()> {
    check_output_dir(&args.out)?;
    let run = Run::open(&args.run, args.backend)
        .with_context(|| format!("opening run {}", args.run.display()))?;
    let cr = if let Some(path) = &args.image {
        run.image_cr(&commonrep_data::image_io::load_rgb(path)?)?
    } else if args.data.source.path().is_some() {
        let seq = load(&args.data)?;
        let d = &run.config.data;
        let view = NetworkView::new(&seq.camera, false, d.width, d.height)?;
        let range = DepthRange::new(d.min_depth, d.max_depth)?;
        let frame = project_frame(&seq, args.frame, &view, &range, d.densify)
            .with_context(|| format!("projecting frame {}", args.frame))?;
        run.depth_cr(&frame.depth)?
    } else {
        bail!("give --image FILE, or a data source (--kitti-raw DRIVE_DIR, ...) and --frame N");
    };
    commonrep_data::image_io::save_gray(&args.out, &cr)?;
    println!("wrote {} ({}x{})", args.out.display(), cr.width, cr.height);
    Ok(())
}

fn bench(args: &flags::BenchArgs) -> Result<()> {
    let config = load_config(&args.config, &args.overrides)?;
    let result = commonrep_train::bench::bench(&config, args.backend, args.steps)?;
    println!("{}", result.to_json());
    Ok(())
}

fn eval(args: &flags::EvalArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let report = evaluate_run(&args.run, &args.options(), &args.out)
        .map_err(eval_error)
        .with_context(|| {
            format!(
                "evaluating {} into {}",
                args.run.display(),
                args.out.display()
            )
        })?;
    println!("{}", report.markdown);
    println!(
        "evaluated {} pairs in {:.1} s; report: {}",
        report.pairs,
        start.elapsed().as_secs_f64(),
        args.out.join("report.md").display()
    );
    Ok(())
}

fn localize(args: &flags::LocalizeArgs) -> Result<()> {
    let start = std::time::Instant::now();
    let report = localize_run(&args.run, &args.options(), &args.out)
        .map_err(eval_error)
        .with_context(|| {
            format!(
                "localising with {} into {}",
                args.run.display(),
                args.out.display()
            )
        })?;
    println!("{}", report.markdown);
    println!(
        "localised {} frames in {:.1} s; report: {}",
        report.frames.len(),
        start.elapsed().as_secs_f64(),
        args.out.join("report.md").display()
    );
    Ok(())
}

fn descriptors(args: &flags::DescriptorArgs) -> Result<()> {
    let settings = args.settings();
    let what = match settings.patch {
        Some(_) => "a CR refiner",
        None => "a descriptor head",
    };
    let record =
        commonrep_train::descriptors::train_descriptors(&args.run, &settings, args.backend)
            .with_context(|| format!("training {what} on {}", args.run.display()))?;
    println!("{record}");
    println!(
        "wrote {}",
        commonrep_train::descriptors::head_dir(&args.run, &settings).display()
    );
    Ok(())
}
