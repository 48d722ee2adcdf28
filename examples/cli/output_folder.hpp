#pragma once
// Output folders that never cost the user a file: an output must not be, hold
// or lie inside an input folder (compared as canonical paths, so a trailing
// slash, `./` or a symlink changes nothing), and an earlier output is replaced
// only when every file in it is one lpuppet wrote (its `.lpuppet-output`
// manifest lists them).
#include <lpuppet/core/error.hpp>
#include <lpuppet/io/file_util.hpp>

#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

namespace lpuppet::cli {

namespace output_detail {

inline std::filesystem::path canonical_of(const std::string& p) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::path c = fs::weakly_canonical(fs::absolute(fs::path(p), ec), ec);
  if (ec) c = fs::absolute(fs::path(p)).lexically_normal();
  if (c.filename().empty()) c = c.parent_path();  // a trailing separator
  return c;
}

/// True when `inner` is `outer` or lies inside it (both canonical).
inline bool within(const std::filesystem::path& inner, const std::filesystem::path& outer) {
  auto i = inner.begin();
  for (auto o = outer.begin(); o != outer.end(); ++o, ++i)
    if (i == inner.end() || *i != *o) return false;
  return true;
}

/// Every entry under `dir` that is not a folder (files, symlinks, others),
/// relative to it, '/'-separated. Throws when the folder cannot be listed
/// whole, so that a check built on it never passes for want of reading.
inline std::vector<std::string> files_under(const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  std::vector<std::string> out;
  std::error_code ec;
  fs::recursive_directory_iterator it(dir, fs::directory_options::none, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    std::error_code e2;
    const fs::file_status st = it->symlink_status(e2);
    if (e2) throw Error(it->path().string(), "cannot be read (" + e2.message() + ")");
    if (!fs::is_directory(st)) out.push_back(it->path().lexically_relative(dir).generic_string());
  }
  if (ec) throw Error(dir.string(), "cannot be listed (" + ec.message() + ")");
  return out;
}

}  // namespace output_detail

/// The manifest an output folder carries: which command wrote the folder
/// ("lpuppet fit") on its first line, then the files it wrote there.
inline const char* kOutputManifest = ".lpuppet-output";

struct Manifest {
  bool found = false;
  std::string kind;             ///< "lpuppet fit", ...
  std::set<std::string> files;  ///< relative, '/'-separated
};

inline Manifest read_manifest(const std::string& dir) {
  Manifest m;
  std::ifstream in(std::filesystem::path(dir) / kOutputManifest);
  if (!in) return m;
  m.found = true;
  std::getline(in, m.kind);
  for (std::string line; std::getline(in, line);)
    if (!line.empty()) m.files.insert(line);
  return m;
}

inline std::string manifest_text(const std::string& kind, const std::set<std::string>& files) {
  std::string text = kind + "\n";
  for (const std::string& f : files) text += f + "\n";
  return text;
}

/// Refuses an existing, non-empty `dir` that is not an earlier output of
/// `kind` (no manifest, or another command's).
/// @param shown  the folder as the user named it, for messages
inline Manifest earlier_output(const std::string& dir, const std::string& kind, const std::string& shown) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::exists(dir, ec)) return {};
  if (!fs::is_directory(dir, ec)) throw Error(shown, "exists and is not a folder");
  if (fs::is_empty(dir, ec)) return {};
  Manifest m = read_manifest(dir);
  if (!m.found)
    throw Error(shown, "is a non-empty folder that is not an earlier lpuppet output (it has no " + std::string(kOutputManifest) +
                         "); choose a new or empty folder");
  if (m.kind != kind)
    throw Error(shown, "is an output of " + (m.kind.empty() ? std::string("another command") : m.kind) + ", not of " + kind +
                         "; choose another folder");
  return m;
}

/// Refuses an output folder that is one of `inputs`, holds one or lies inside
/// one. Each input is (path, what it is: "the puppet folder", ...).
inline void check_output_apart(const std::string& out, const std::vector<std::pair<std::string, std::string>>& inputs) {
  const std::filesystem::path o = output_detail::canonical_of(out);
  for (const auto& [path, what] : inputs) {
    if (path.empty()) continue;
    const std::filesystem::path in = output_detail::canonical_of(path);
    if (in == o) throw Error(out, "is " + what + " (" + path + "); choose another output folder");
    if (output_detail::within(in, o)) throw Error(out, "holds " + what + " (" + path + "); choose another output folder");
    if (output_detail::within(o, in)) throw Error(out, "is inside " + what + " (" + path + "); choose another output folder");
  }
}

/// The manifest of a folder written file by file (lpuppet fit): each file is
/// listed before it is written, so a file the manifest does not list is the
/// user's, and lpuppet never writes over it.
class FolderManifest {
 public:
  /// @param kind  the command, "lpuppet fit"
  FolderManifest(std::string dir, std::string kind) : dir_(std::move(dir)), kind_(std::move(kind)) {}

  /// Refuses a non-empty folder that is not an earlier output of this
  /// command, a `planned` file (relative path) that exists and is not
  /// listed, and an unlisted file under `replaced` (a subfolder to be
  /// replaced whole; "" none).
  void check(const std::vector<std::string>& planned, const std::string& replaced) {
    namespace fs = std::filesystem;
    listed_ = earlier_output(dir_, kind_, dir_).files;
    std::error_code ec;
    auto refuse = [&](const std::string& f) {
      throw Error(dir_, "holds " + f + ", which lpuppet did not write; not writing over it (move the file, or choose another output folder)");
    };
    for (const std::string& f : planned)
      if (fs::exists(fs::path(dir_) / f, ec) && !listed_.count(f)) refuse(f);
    if (!replaced.empty() && fs::is_directory(fs::path(dir_) / replaced, ec))
      for (const std::string& f : output_detail::files_under(fs::path(dir_) / replaced))
        if (!listed_.count(replaced + "/" + f) && f != "check.png") refuse(replaced + "/" + f);  // lpuppet check's picture
  }

  /// Lists `files` (relative paths), before they are written.
  void add(const std::vector<std::string>& files) {
    bool fresh = !written_;
    for (const std::string& f : files)
      if (!f.empty()) fresh |= listed_.insert(f).second;
    if (!fresh) return;
    io_detail::write_file_atomic((std::filesystem::path(dir_) / kOutputManifest).string(), manifest_text(kind_, listed_));
    written_ = true;
  }

 private:
  std::string dir_, kind_;
  std::set<std::string> listed_;
  bool written_ = false;
};

/// An output folder written whole or not at all: the work goes into a temporary
/// sibling folder, which replaces the target only when everything is written.
class OutputFolder {
 public:
  /// @param target  the folder to produce
  /// @param inputs  folders and files the command reads: the target may not
  ///                be, hold or lie inside any of them
  /// @param kind    the command, "lpuppet animate": an earlier output is
  ///                 replaced only if that command wrote it
  OutputFolder(std::string target, std::string kind, const std::vector<std::pair<std::string, std::string>>& inputs = {})
      : shown_(std::move(target)), kind_(std::move(kind)) {
    namespace fs = std::filesystem;
    check_output_apart(shown_, inputs);
    // The folder itself: absolute, without `.`, `..` or a trailing separator.
    fs::path t = fs::absolute(fs::path(shown_)).lexically_normal();
    if (t.filename().empty()) t = t.parent_path();
    if (t.filename().empty() || t.filename() == "." || t.filename() == ".." || t == t.root_path())
      throw Error(shown_, "cannot be an output folder (name a folder to create or replace)");
    target_ = t.string();
    check_replaceable();
    std::error_code ec;
    const fs::path parent = t.parent_path();
    fs::create_directories(parent, ec);
    if (ec) throw Error(parent.string(), "cannot create the folder (" + ec.message() + ")");
    tmp_ = (parent / ("." + t.filename().string() + ".tmp-" + io_detail::unique_suffix())).string();
    if (!fs::create_directory(tmp_, ec) || ec) throw Error(tmp_, "cannot create the folder (" + ec.message() + ")");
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

  /// Writes the manifest and puts the finished folder in place of the target:
  /// the old folder (checked again) moved aside, the new one in, the old one
  /// removed; on a failure the old folder is put back.
  void commit() {
    namespace fs = std::filesystem;
    const std::vector<std::string> files = output_detail::files_under(tmp_);
    io_detail::write_file_atomic((fs::path(tmp_) / kOutputManifest).string(),
                                 manifest_text(kind_, std::set<std::string>(files.begin(), files.end())));
    check_replaceable();  // again: the user may have added a file while the work ran
    std::error_code ec;
    const fs::path t(target_);
    if (fs::exists(t, ec)) {
      const fs::path old = t.parent_path() / ("." + t.filename().string() + ".old-" + io_detail::unique_suffix());
      fs::rename(t, old, ec);
      if (ec) throw Error(shown_, "cannot replace the folder (" + ec.message() + ")");
      fs::rename(tmp_, t, ec);
      if (ec) {
        const std::string why = ec.message();
        fs::rename(old, t, ec);
        throw Error(shown_, "cannot move the output into place (" + why + ")");
      }
      fs::remove_all(old, ec);
    } else {
      fs::rename(tmp_, t, ec);
      if (ec) throw Error(shown_, "cannot move the output into place (" + ec.message() + ")");
    }
    committed_ = true;
  }

 private:
  /// Refuses a target that is not new, empty or an earlier output of this
  /// command holding only what lpuppet wrote.
  void check_replaceable() const {
    const Manifest earlier = earlier_output(target_, kind_, shown_);
    if (earlier.found)
      for (const std::string& f : output_detail::files_under(target_))
        if (f != kOutputManifest && !earlier.files.count(f))
          throw Error(shown_, "holds " + f + ", which lpuppet did not write; not replacing the folder (move the file, or choose another output folder)");
  }

  std::string shown_, target_, kind_, tmp_;
  bool committed_ = false;
};

}  // namespace lpuppet::cli
