//! The `matany` command line: physically based materials for any 3D mesh.

mod cmd;
mod common;
mod lighting;

use clap::{Parser, Subcommand};

/// mimalloc instead of glibc's allocator: the neural stages allocate and free large tensors
/// constantly, and glibc hands that memory back to the OS and faults it in again each time
/// (a third of a training step went to zeroing fresh pages).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `purge_delay` option (`mi_option_e` value 15): −1 keeps freed memory mapped for
/// reuse instead of returning it to the OS.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Physically based materials (albedo, roughness, metallic, normal maps) for any 3D mesh.
#[derive(Parser)]
#[command(name = "matany", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Give a mesh PBR materials: GLB, maps, relit preview and report in one folder.
    Paint(cmd::paint::Args),
    /// Paint (or render datasets for) many items: resumable, shardable across machines.
    Batch(cmd::batch::Args),
    /// Describe a mesh: geometry, UVs, materials, textures, bounds.
    Info(cmd::info::Args),
    /// Convert a mesh to GLB or OBJ, unwrapping UVs when needed.
    Convert(cmd::convert::Args),
    /// Render material, geometry and lit passes from the reference views.
    Render(cmd::render::Args),
    /// A relit turntable: contact sheet PNG and animated GIF.
    Preview(cmd::preview::Args),
    /// Render synthetic Material3D-style training data.
    Dataset(cmd::dataset::Args),
    /// Train the compact estimator or refiner.
    Train(cmd::train::Args),
    /// Measure the compact models against ground truth on held-out data, beside baselines.
    Eval(cmd::eval::Args),
    /// Write an example mesh that matany generates itself (no downloads needed).
    Example(cmd::example::Args),
    /// Download a model from the Hugging Face hub into the local cache, for `--model ORG/NAME`.
    Download(cmd::download::Args),
    /// Write the Blender add-on (paint the selected objects from Blender's sidebar) as a zip.
    BlenderAddon(cmd::blender_addon::Args),
}

#[allow(unsafe_code)]
fn configure_runtime() {
    // SAFETY: sets a documented mimalloc option; called before any other thread exists.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    // SAFETY: still single-threaded; nothing reads the environment concurrently.
    unsafe { matany_kernels::pool::set_thread_defaults() };
    matany_kernels::pool::init_global_pool();
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Paint(args) => cmd::paint::run(args),
        Command::Batch(args) => cmd::batch::run(args),
        Command::Info(args) => cmd::info::run(args),
        Command::Convert(args) => cmd::convert::run(args),
        Command::Example(args) => cmd::example::run(args),
        Command::Dataset(args) => cmd::dataset::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Preview(args) => cmd::preview::run(args),
        Command::Download(args) => cmd::download::run(args),
        Command::BlenderAddon(args) => cmd::blender_addon::run(args),
    }
}

fn main() -> std::process::ExitCode {
    configure_runtime();
    let cli = Cli::parse();
    // Every command runs on a worker of rayon's pool, so that its kernels split work without
    // waking and waiting on the main thread each time (`matany_kernels::pool`) — except batch,
    // whose own threads wait on its items and which sends each item to the pool itself.
    let result = if matches!(cli.command, Command::Batch(_)) { run(cli.command) } else { matany_kernels::pool::on_pool(|| run(cli.command)) };
    common::exit(result)
}
