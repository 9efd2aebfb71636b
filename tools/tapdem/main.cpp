// tapdem: the one executable; dispatches to the registered subcommands and maps errors to exit codes.
#include <omp.h>

#include <algorithm>
#include <iostream>
#include <memory>

#include "host/errors.hpp"
#include "kernels/forces.hpp"
#include "tools/tapdem/commands.hpp"

namespace tapdem::cli {
std::vector<Command>& registry() {
  static std::vector<Command> r;
  return r;
}
}  // namespace tapdem::cli

namespace {
void select_force_isa(const std::string& name) {
  using namespace tapdem;
  if (name == "auto") return;
  std::string have;
  for (int k = 0; k < kNumForceIsas; ++k) {
    const auto isa = static_cast<ForceIsa>(k);
    if (name == force_isa_name(isa)) {
      if (set_force_isa(isa)) return;
      break;
    }
  }
  for (int k = 0; k < kNumForceIsas; ++k)
    if (force_isa_available(static_cast<ForceIsa>(k)))
      have += std::string(have.empty() ? "" : ", ") + force_isa_name(static_cast<ForceIsa>(k));
  throw InputError("--isa (or TAPDEM_ISA) = " + name + ": must be auto or an instruction set this build and CPU " +
                   "have (" + have + ")");
}
}  // namespace

int main(int argc, char** argv) {
  using namespace tapdem;
  CLI::App app{"tapdem: DEM of tapped granular piles and the analysis of their settled frames"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("tapdem ") + TAPDEM_VERSION);
  auto& cmds = cli::registry();
  std::sort(cmds.begin(), cmds.end(), [](auto& a, auto& b) { return a.order < b.order; });
  std::string isa = "auto";
  app.add_option("--isa", isa,
                 "contact-force instruction set: auto (the best this CPU has), base, avx2 or avx512; every one gives "
                 "the same numbers")
      ->envname("TAPDEM_ISA")
      ->capture_default_str();
  app.fallthrough();  // `tapdem bench --isa base ...` as well as `tapdem --isa base bench ...`
  std::function<int()> action;
  for (auto& c : cmds) {
    CLI::App* sub = app.add_subcommand(c.name, c.help);
    auto act = std::make_shared<std::function<int()>>(c.setup(*sub));
    sub->callback([act, &action] { action = *act; });
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? 0 : kExitBadInput;
  }
  try {
    select_force_isa(isa);
    return action ? action() : kExitBadInput;
  } catch (const InputError& e) {
    std::cerr << "tapdem: error: " << e.what() << "\n";
    return kExitBadInput;
  } catch (const RuntimeFailure& e) {
    std::cerr << "tapdem: simulation failure: " << e.what() << "\n";
    return kExitRuntime;
  } catch (const IoError& e) {
    std::cerr << "tapdem: I/O error: " << e.what() << "\n";
    return kExitIo;
  } catch (const std::exception& e) {
    std::cerr << "tapdem: internal error: " << e.what() << "\n";
    return 1;
  }
}
