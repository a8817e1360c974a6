// FlowMDM Compose: a Flamenco v3 custom job type, one task per timeline, each running the headless batch.
//
// Install: copy this file into the Manager's `scripts/` folder (beside flamenco-manager) and restart it.
// The Manager's job compiler cannot list folders, so the submitter names the timeline files
// (`timeline_files`, comma-separated names inside `timelines`). Every task runs
//   PYTHON -c <put REPOSITORY on sys.path; run flowmdm_blender.batch> TIMELINES/NAME.json --out SCENES/STEM.blend
//       [--render PREVIEWS/STEM.png] [--summary SUMMARIES/STEM.json] --steps N --seed S [EXTRA ...]
// The batch is idempotent (a finished timeline is skipped, exit 0), writes outputs atomically under lock
// files, and exits non-zero on failure, so Flamenco's task retries and requeues are safe.

const JOB_TYPE = {
    label: "FlowMDM Compose",
    description: "Compose FlowMDM timelines into animated .blend scenes, one task per timeline",
    settings: [
        { key: "repository", type: "string", subtype: "dir_path", required: true,
          description: "The FlowMDM-for-Blender checkout, the same path on every Worker" },
        { key: "python", type: "string", subtype: "file_path", required: true,
          description: "The project's Python (its .venv/bin/python: bpy, torch)" },
        { key: "timelines", type: "string", subtype: "dir_path", required: true,
          description: "Folder holding the timeline JSON files" },
        { key: "timeline_files", type: "string", required: true,
          description: "Comma-separated timeline file names in that folder, e.g. shot_010.json,shot_020.json" },
        { key: "scenes", type: "string", subtype: "dir_path", required: true,
          description: "Folder for the .blend scenes (one per timeline)" },
        { key: "previews", type: "string", subtype: "dir_path", required: false,
          description: "Folder for preview PNGs (empty: no previews)" },
        { key: "summaries", type: "string", subtype: "dir_path", required: false,
          description: "Folder for each task's JSON summary (empty: none)" },
        { key: "steps", type: "int32", default: 50, description: "Denoising steps" },
        { key: "seed", type: "int32", default: 42, description: "Seed (the same for every timeline, as the batch)" },
        { key: "extra_args", type: "string", required: false,
          description: "More batch options, space-separated, e.g. --checkpoint /models/babel.pt --device cuda" },
    ],
};

// Runs the batch as `python -m flowmdm_blender.batch` would, from any working folder.
function bootstrap(repository) {
    return "import runpy, sys; sys.path.insert(0, " + JSON.stringify(repository) + "); " +
        "sys.argv[0] = 'flowmdm_blender.batch'; runpy.run_module('flowmdm_blender.batch', run_name='__main__')";
}

function joinPath(folder, name) {
    return /[\/\\]$/.test(folder) ? folder + name : folder + "/" + name;
}

function stemOf(name) {
    return name.replace(/\.json$/i, "");
}

function batchArgs(settings, name) {
    const stem = stemOf(name);
    let args = ["-c", bootstrap(settings.repository), joinPath(settings.timelines, name),
                "--out", joinPath(settings.scenes, stem + ".blend")];
    if (settings.previews) {
        args = args.concat(["--render", joinPath(settings.previews, stem + ".png")]);
    }
    if (settings.summaries) {
        args = args.concat(["--summary", joinPath(settings.summaries, stem + ".json")]);
    }
    args = args.concat(["--steps", String(settings.steps), "--seed", String(settings.seed), "--log-level", "info"]);
    const extra = (settings.extra_args || "").split(" ").filter(function (arg) { return arg.length > 0; });
    return args.concat(extra);
}

function timelineNames(settings) {
    const names = String(settings.timeline_files || "").split(",")
        .map(function (name) { return name.trim(); })
        .filter(function (name) { return name.length > 0; });
    if (names.length === 0) {
        throw "timeline_files is empty: name the timeline JSON files to compose, e.g. shot_010.json,shot_020.json";
    }
    names.forEach(function (name) {
        if (!/\.json$/i.test(name) || /[\/\\]/.test(name)) {
            throw "timeline_files: " + JSON.stringify(name) + " is not a .json file name inside the timelines folder";
        }
    });
    return names;
}

function compileJob(job) {
    const settings = job.settings;
    timelineNames(settings).forEach(function (name) {
        const task = author.Task("compose-" + stemOf(name), "misc");
        task.addCommand(author.Command("exec", { exe: settings.python, args: batchArgs(settings, name) }));
        job.addTask(task);
    });
}
