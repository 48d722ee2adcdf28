#pragma once
/// @file error.hpp
/// One exception type for every bad input: it names the file and the problem,
/// so the command-line tool prints one line `file: problem` and exits non-zero.
#include <stdexcept>
#include <string>
#include <utility>

namespace lpuppet {

class Error : public std::runtime_error {
 public:
  /// @param file     the file (or folder, or option) the problem is in; may be empty
  /// @param problem  what is wrong, in a few words
  Error(std::string file, std::string problem)
      : std::runtime_error(file.empty() ? problem : file + ": " + problem),
        file_(std::move(file)),
        problem_(std::move(problem)) {}
  const std::string& file() const noexcept { return file_; }
  const std::string& problem() const noexcept { return problem_; }

 private:
  std::string file_;
  std::string problem_;
};

}  // namespace lpuppet
