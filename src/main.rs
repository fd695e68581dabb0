//! The `scene2nerf` command line: one subcommand a stage of the pipeline (DESIGN.md). Each
//! subcommand's arguments and their validation live in `cli/<name>.rs`; the work itself is in
//! the library. Errors print their whole context chain once and exit with status 1.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(name = "scene2nerf", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert camera poses between Blender, Mitsuba and NeRF formats.
    Convert(cli::convert::Args),
    /// Place N cameras around a centre or fitted to an object of a scene.
    Sweep(cli::sweep::Args),
    /// Render time-resolved (transient) images of a scene.
    Render(cli::render::Args),
    /// Split transient renders into direct and indirect images.
    Separate(cli::separate::Args),
    /// Turn clean transient renders into what a SPAD camera records.
    Spad(cli::spad::Args),
    /// Train a radiance field on a NeRF-synthetic style dataset.
    Train(cli::train::Args),
    /// Render a trained radiance field at a dataset's views and measure PSNR/SSIM.
    Eval(cli::eval::Args),
    /// Render a trained radiance field at any poses.
    RenderNerf(cli::render_nerf::Args),
    /// Extract a mesh from a trained radiance field's density.
    Mesh(cli::mesh::Args),
    /// Write a run's direct and indirect datasets for external NeRF tools.
    Export(cli::export::Args),
    /// Run the whole pipeline on a scene: sweep, render, separate, train, evaluate, report.
    Run(cli::run::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Convert(args) => cli::convert::run(args),
        Command::Sweep(args) => cli::sweep::run(args),
        Command::Render(args) => cli::render::run(args),
        Command::Separate(args) => cli::separate::run(args),
        Command::Spad(args) => cli::spad::run(args),
        Command::Train(args) => cli::train::run(args),
        Command::Eval(args) => cli::eval::run(args),
        Command::RenderNerf(args) => cli::render_nerf::run(args),
        Command::Mesh(args) => cli::mesh::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Run(args) => cli::run::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
