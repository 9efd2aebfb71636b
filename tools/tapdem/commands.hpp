// Registry of tapdem subcommands: each cmd_*.cpp adds itself with a static Registration.
#pragma once

#include <CLI/CLI.hpp>

#include <functional>
#include <string>
#include <vector>

namespace tapdem::cli {

// A subcommand's set-up: it adds options to `sub` and returns the action run after parsing; the
// action returns the process exit code (see host/errors.hpp).
using Setup = std::function<std::function<int()>(CLI::App& sub)>;

struct Command {
  std::string name, help;
  Setup setup;
  int order;  // position in --help
};

std::vector<Command>& registry();

struct Registration {
  Registration(std::string name, std::string help, int order, Setup setup) {
    registry().push_back({std::move(name), std::move(help), std::move(setup), order});
  }
};

}  // namespace tapdem::cli
