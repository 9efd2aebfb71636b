// `tapdem run`, `tapdem resume` and `tapdem info`: the host layer's run directory commands.
#include <iostream>
#include <memory>

#include "host/runner.hpp"
#include "demo_scene.hpp"
#include "host/scene.hpp"
#include "tools/tapdem/commands.hpp"

namespace {
using namespace tapdem;

cli::Registration run_cmd(
    "run", "Pour, tap and analyse a scene into a run directory (results.h5, checkpoints)", 20,
    [](CLI::App& sub) {
      struct Args {
        std::string scene, out;
        std::vector<std::string> set;
        RunOptions o;
        bool quiet = false;
      };
      auto a = std::make_shared<Args>();
      sub.add_option("SCENE", a->scene, "scene file (TOML); default: the embedded demo scene");
      sub.add_option("--out", a->out, "run directory (default: runs/<scene name>)");
      sub.add_option("--threads", a->o.threads, "OpenMP threads (0: all cores)");
      sub.add_option("--realization", a->o.realization, "run only realization K (0-based)");
      sub.add_option("--batch", a->o.batch,
                     "step B realizations together in one batched engine (same results as one at a time)");
      sub.add_option("--engines", a->o.engines,
                     "deal a batch out to E engines, each stepped by one host thread (0: one per thread "
                     "where the threads divide the batch or the whole batch is under 2,000 grains; "
                     "1: one engine on all threads; same results)");
      sub.add_option("--set", a->set, "override a scene key, KEY=VALUE (repeatable)");
      sub.add_flag("--overwrite", a->o.overwrite, "replace an existing run directory");
      sub.add_flag("--quiet", a->quiet, "no progress output");
      return std::function<int()>([a] {
        const Scene s = a->scene.empty() ? parse_scene(kDemoSceneToml, "<embedded scenes/demo.toml>", a->set)
                                         : load_scene(a->scene, a->set);
        a->o.out_dir = a->out.empty() ? "runs/" + (s.name.empty() ? std::string("run") : s.name) : a->out;
        if (a->quiet) a->o.progress = 0;
        const int rc = run_scene(s, a->o);
        if (rc == 0 && !a->quiet) std::cerr << "tapdem: results in " << a->o.out_dir << "/results.h5\n";
        return rc;
      });
    });

cli::Registration resume_cmd(
    "resume", "Continue a run directory from its last completed tap", 21, [](CLI::App& sub) {
      struct Args {
        std::string dir;
        RunOptions o;
        bool quiet = false;
      };
      auto a = std::make_shared<Args>();
      sub.add_option("RUNDIR", a->dir, "run directory")->required();
      sub.add_option("--threads", a->o.threads, "OpenMP threads (0: all cores)");
      sub.add_option("--engines", a->o.engines, "a batched run's engines, as for `tapdem run` (same results)");
      sub.add_flag("--quiet", a->quiet, "no progress output");
      return std::function<int()>([a] {
        if (a->quiet) a->o.progress = 0;
        return resume_run(a->dir, a->o);
      });
    });

cli::Registration info_cmd("info", "What a run directory holds and how far it got", 22,
                           [](CLI::App& sub) {
                             auto dir = std::make_shared<std::string>();
                             sub.add_option("RUNDIR", *dir, "run directory")->required();
                             return std::function<int()>([dir] {
                               std::cout << run_info(*dir);
                               return 0;
                             });
                           });
}  // namespace
