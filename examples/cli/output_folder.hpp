#pragma once
// An output folder written whole or not at all: the work goes into a temporary
// sibling folder, which replaces the target only when everything is written.
#include <lpuppet/core/error.hpp>

#include <chrono>
#include <filesystem>
#include <string>
#include <system_error>

namespace lpuppet::cli {

class OutputFolder {
 public:
  /// @param target  the folder to produce
  /// @param marker  a file that identifies an earlier output of the same kind
  ///                (a non-empty target without it is not replaced)
  OutputFolder(std::string target, std::string marker) : target_(std::move(target)) {
    namespace fs = std::filesystem;
    std::error_code ec;
    if (fs::exists(target_, ec)) {
      if (!fs::is_directory(target_, ec)) throw Error(target_, "exists and is not a folder");
      if (!fs::is_empty(target_, ec) && !fs::exists(fs::path(target_) / marker, ec))
        throw Error(target_, "is a non-empty folder that is not an earlier output; not replacing it");
    }
    const fs::path parent = fs::absolute(fs::path(target_)).parent_path();
    fs::create_directories(parent, ec);
    if (ec) throw Error(parent.string(), "cannot create the folder (" + ec.message() + ")");
    const auto stamp = std::chrono::steady_clock::now().time_since_epoch().count();
    tmp_ = (parent / ("." + fs::path(target_).filename().string() + ".tmp-" + std::to_string(stamp))).string();
    fs::create_directories(tmp_, ec);
    if (ec) throw Error(tmp_, "cannot create the folder (" + ec.message() + ")");
  }
  ~OutputFolder() {
    if (!committed_) {
      std::error_code ec;
      std::filesystem::remove_all(tmp_, ec);
    }
  }
  OutputFolder(const OutputFolder&) = delete;
  OutputFolder& operator=(const OutputFolder&) = delete;

  /// Where to write now.
  const std::string& path() const { return tmp_; }

  /// Puts the finished folder in place of the target.
  void commit() {
    namespace fs = std::filesystem;
    std::error_code ec;
    if (fs::exists(target_, ec)) {
      fs::remove_all(target_, ec);
      if (ec) throw Error(target_, "cannot replace the folder (" + ec.message() + ")");
    }
    fs::rename(tmp_, target_, ec);
    if (ec) throw Error(target_, "cannot move the output into place (" + ec.message() + ")");
    committed_ = true;
  }

 private:
  std::string target_, tmp_;
  bool committed_ = false;
};

}  // namespace lpuppet::cli
