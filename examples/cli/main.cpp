// lpuppet: the command-line tool. `lpuppet COMMAND --help` for each command.
#include <lpuppet/core/error.hpp>
#include <lpuppet/version.hpp>

#include <cstring>
#include <filesystem>
#include <exception>
#include <iostream>
#include <new>

#include "args.hpp"
#include "commands.hpp"

namespace {
const char* kUsage =
    "lpuppet: pose capture of hand-drawn cartoon characters with layered puppets\n"
    "\n"
    "usage: lpuppet COMMAND [options]    (lpuppet COMMAND --help for its options)\n"
    "       lpuppet --version\n"
    "\n"
    "commands:\n"
    "  generate   make a cartoon character puppet, posed frames and their ground truth\n"
    "  check      validate a puppet folder and draw its layers, meshes, handles, joints, weights\n"
    "  fit        fit a puppet to frames: poses, labels, warped and overlay images, tracks\n"
    "  render     render a puppet at the poses of a poses.json\n"
    "  animate    in-betweens through key poses: images, a video, a GIF, a contact sheet\n"
    "  retarget   carry a puppet's poses to another puppet (motion transfer), then animate\n"
    "  propagate  carry a layer's new drawing into every fitted frame (edit propagation)\n"
    "  demo       generate a character, fit it and put the fits to use (animate, propagate, retarget), into one folder\n";
}

int main(int argc, char** argv) {
  using namespace lpuppet::cli;
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") || !std::strcmp(argv[1], "help")) {
    (argc < 2 ? std::cerr : std::cout) << kUsage;
    return argc < 2 ? 2 : 0;
  }
  if (!std::strcmp(argv[1], "--version") || !std::strcmp(argv[1], "version")) {
    std::cout << "lpuppet " << LPUPPET_VERSION << "\n";
    return 0;
  }
  const std::string cmd = argv[1];
  try {
    if (cmd == "render") return run_render(argc, argv);
    if (cmd == "generate") return run_generate(argc, argv);
    if (cmd == "check") return run_check(argc, argv);
    if (cmd == "demo") return run_demo(argc, argv);
    if (cmd == "fit") return run_fit(argc, argv);
    if (cmd == "animate") return run_animate(argc, argv);
    if (cmd == "retarget") return run_retarget(argc, argv);
    if (cmd == "propagate") return run_propagate(argc, argv);
    std::cerr << "lpuppet: unknown command '" << cmd << "' (see lpuppet --help)\n";
    return 2;
  } catch (const UsageError& e) {
    std::cerr << "lpuppet " << cmd << ": " << e.what() << "\n";
    return 2;
  } catch (const lpuppet::Error& e) {
    std::cerr << "lpuppet " << cmd << ": " << e.what() << "\n";
    return 1;
  } catch (const std::filesystem::filesystem_error& e) {
    const std::string path = e.path1().empty() ? std::string() : e.path1().string() + ": ";
    std::cerr << "lpuppet " << cmd << ": " << path << e.code().message() << "\n";
    return 1;
  } catch (const std::bad_alloc&) {
    std::cerr << "lpuppet " << cmd << ": out of memory\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "lpuppet " << cmd << ": " << e.what() << "\n";
    return 1;
  }
}
