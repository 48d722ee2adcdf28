// Tests of io/pose_io.hpp: poses as JSON (docs/method.md §10 poses.json), the points of
// --track and tracks.json — round trips and validation messages.
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <lpuppet/io/pose_io.hpp>
#include <nlohmann/json.hpp>
#include <string>

namespace fs = std::filesystem;
using namespace lpuppet;
using nlohmann::json;

namespace {

fs::path pose_tmp() {
  static const fs::path dir = [] {
    const fs::path d = fs::path(LPUPPET_TEST_TMP) / "pose_io";
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

/// A puppet with names and handles only: that is all poses need.
Puppet test_puppet() {
  Puppet p;
  p.width = 100;
  p.height = 80;
  p.layers.resize(3);
  p.layers[0].name = "torso";
  p.layers[0].handles = {Vec2d(50, 40), Vec2d(50, 60)};
  p.layers[1].name = "arm.L";
  p.layers[1].parent = 0;
  p.layers[1].handles = {Vec2d(70, 40)};
  p.layers[2].name = "t\u00eate";  // UTF-8 name
  p.layers[2].parent = 0;
  p.layers[2].handles = {Vec2d(50, 20)};
  return p;
}

Pose test_pose(const Puppet& p, double k) {
  Pose pose = Pose::reference(p);
  pose.scale = 1.0 + 0.1 * k;
  for (std::size_t l = 0; l < pose.layers.size(); ++l)
    for (Eigen::Index i = 0; i < pose.layers[l].size(); ++i)
      pose.layers[l][i] = 0.1 * k + 1.0 / 3.0 * static_cast<double>(l) - 0.7 * static_cast<double>(i);
  return pose;
}

void write_text(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << text;
}
std::string read_text(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  FAIL_CHECK("no lpuppet::Error thrown");
  return "";
}
bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }
#define CHECK_HAS(message, part) CHECK_MESSAGE(has(message, part), message)

bool same_pose(const Pose& a, const Pose& b) {
  if (a.scale != b.scale || a.layers.size() != b.layers.size()) return false;
  for (std::size_t l = 0; l < a.layers.size(); ++l)
    if (a.layers[l].size() != b.layers[l].size() || a.layers[l] != b.layers[l]) return false;
  return true;
}

}  // namespace

TEST_CASE("pose_io: pose_to_json / pose_from_json round trip exactly") {
  const Puppet p = test_puppet();
  const Pose pose = test_pose(p, 3);
  const json j = pose_to_json(p, pose);
  CHECK(j["scale"] == pose.scale);
  REQUIRE(j["layers"].contains("arm.L"));
  CHECK(j["layers"]["torso"].size() == 2);
  CHECK(j["layers"]["torso"][1][0] == pose.layers[0][3]);
  // Through text as well (doubles are written to round-trip).
  const Pose back = pose_from_json(p, json::parse(j.dump()), "pose.json");
  CHECK(same_pose(back, pose));
  CHECK(back.fits(p));
}

TEST_CASE("pose_io: pose_from_json validation") {
  const Puppet p = test_puppet();
  json j = pose_to_json(p, test_pose(p, 1));
  auto err = [&](const json& jj) { return error_of([&] { pose_from_json(p, jj, "f.json"); }); };
  SUBCASE("not an object") { CHECK_HAS(err(json::array()), "f.json: a pose must be an object, not an array"); }
  SUBCASE("missing layer") {
    j["layers"].erase("arm.L");
    CHECK_HAS(err(j), "f.json: field \"layers\" is missing layer 'arm.L'");
  }
  SUBCASE("unknown layer") {
    j["layers"]["leg"] = json::array({{0, 0, 0}});
    CHECK_HAS(err(j), "unknown layer 'leg'");
  }
  SUBCASE("wrong handle count") {
    j["layers"]["torso"].erase(1);
    CHECK_HAS(err(j), "layer 'torso': 1 handle transforms given, the puppet has 2 handles");
  }
  SUBCASE("null, strings and short triples") {
    j["layers"]["arm.L"][0][1] = nullptr;
    CHECK_HAS(err(j), "layer 'arm.L': handle 0 tx must be a number, not null");
    j = pose_to_json(p, test_pose(p, 1));
    j["layers"]["arm.L"][0] = json::array({1, 2});
    CHECK_HAS(err(j), "handle 0 must be [θ, tx, ty] (three numbers)");
    j = pose_to_json(p, test_pose(p, 1));
    j["layers"]["torso"] = "none";
    CHECK_HAS(err(j), "layer 'torso': must be an array");
    j = pose_to_json(p, test_pose(p, 1));
    j["scale"] = "1";
    CHECK_HAS(err(j), "field \"scale\" must be a number, not a string");
  }
  SUBCASE("absurd numbers") {
    j["layers"]["torso"][0][2] = 1e308;
    CHECK_HAS(err(j), "handle 0 ty is 1e+308, out of range");
    j = pose_to_json(p, test_pose(p, 1));
    j["scale"] = 0.0;
    CHECK_HAS(err(j), "field \"scale\" is 0");
    j["scale"] = -1.0;
    CHECK_HAS(err(j), "field \"scale\"");
    j.erase("scale");  // optional: the reference scale
    CHECK(pose_from_json(p, j, "pose.json").scale == 1.0);
  }
  SUBCASE("unknown field") {
    j["energy"] = 1;
    CHECK_HAS(err(j), "unknown field \"energy\"");
  }
  SUBCASE("writing refuses what cannot be read back") {
    Pose bad = test_pose(p, 1);
    bad.layers[1][0] = std::numeric_limits<double>::quiet_NaN();
    CHECK_HAS(error_of([&] { pose_to_json(p, bad); }), "not finite");
    bad = test_pose(p, 1);
    bad.layers.pop_back();
    CHECK_HAS(error_of([&] { pose_to_json(p, bad); }), "does not fit the puppet");
  }
}

TEST_CASE("pose_io: poses.json round trip and format") {
  const Puppet p = test_puppet();
  std::vector<PoseFrame> frames(3);
  frames[0].image = "walk_01.png";
  frames[0].pose = Pose::reference(p);
  frames[0].confidence = 1;
  frames[1].image = "walk_02.png";
  frames[1].parent = "walk_01.png";
  frames[1].pose = test_pose(p, 1);
  frames[1].energy = 12.5;
  frames[1].confidence = 0.93;
  frames[1].seconds = 0.8;
  frames[2].image = "walk \"3\".png";
  frames[2].parent = "walk_02.png";
  frames[2].pose = test_pose(p, 2);
  frames[2].energy = 1.0 / 7.0;
  const std::string path = (pose_tmp() / "poses.json").string();
  write_poses(path, p, frames);
  const std::vector<PoseFrame> back = read_poses(path, p);
  REQUIRE(back.size() == frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    CHECK(back[i].image == frames[i].image);
    CHECK(back[i].parent == frames[i].parent);
    CHECK(same_pose(back[i].pose, frames[i].pose));
    CHECK(back[i].energy == frames[i].energy);
    CHECK(back[i].confidence == frames[i].confidence);
    CHECK(back[i].seconds == frames[i].seconds);
  }
  // docs/method.md §10: {"frames": [{"image", "parent", "scale", "layers", "energy", "confidence", "seconds"}]}
  const std::string text = read_text(path);
  const json j = json::parse(text);
  REQUIRE(j.is_object());
  CHECK(j.size() == 1);
  REQUIRE(j["frames"].is_array());
  CHECK(j["frames"][1]["layers"]["t\u00eate"].size() == 1);
  std::size_t last = 0;
  for (const char* key : {"\"image\"", "\"parent\"", "\"scale\"", "\"layers\"", "\"energy\"", "\"confidence\"", "\"seconds\""}) {
    const std::size_t at = text.find(key);
    CHECK_MESSAGE(at != std::string::npos, key);
    CHECK_MESSAGE(at >= last, key);
    last = at;
  }
  for (const auto& e : fs::directory_iterator(pose_tmp())) CHECK(!has(e.path().filename().string(), ".tmp-"));

  SUBCASE("optional fields default") {
    write_text(pose_tmp() / "min.json",
               R"({"frames": [{"image": "a.png", "layers": {"torso": [[0,0,0],[0,0,0]],
                  "arm.L": [[0,0,0]], "t\u00eate": [[0.5,1,2]]}}]})");
    const auto f = read_poses((pose_tmp() / "min.json").string(), p);
    REQUIRE(f.size() == 1);
    CHECK(f[0].parent.empty());
    CHECK(f[0].pose.scale == 1.0);
    CHECK(f[0].energy == 0);
    CHECK(f[0].pose.layers[2][0] == 0.5);
  }
}

TEST_CASE("pose_io: poses.json validation") {
  const Puppet p = test_puppet();
  const fs::path file = pose_tmp() / "bad_poses.json";
  auto err = [&](const std::string& text) {
    write_text(file, text);
    const std::string m = error_of([&] { read_poses(file.string(), p); });
    CHECK_HAS(m, file.string());
    return m;
  };
  const std::string layers = R"("layers": {"torso": [[0,0,0],[0,0,0]], "arm.L": [[0,0,0]], "t\u00eate": [[0,0,0]]})";
  SUBCASE("file not found") {
    CHECK_HAS(error_of([&] { read_poses((pose_tmp() / "nope.json").string(), p); }), "file not found");
  }
  SUBCASE("invalid JSON") { CHECK_HAS(err("{\"frames\": [}"), "invalid JSON"); }
  SUBCASE("no frames") { CHECK_HAS(err("{}"), "missing field \"frames\""); }
  SUBCASE("frames not an array") { CHECK_HAS(err("{\"frames\": {}}"), "field \"frames\" must be an array, not an object"); }
  SUBCASE("frame not an object") { CHECK_HAS(err("{\"frames\": [null]}"), "frames[0]: a frame must be an object, not null"); }
  SUBCASE("missing image") { CHECK_HAS(err("{\"frames\": [{\"scale\": 1, " + layers + "}]}"), "frames[0]: missing field \"image\""); }
  SUBCASE("unknown frame field") {
    CHECK_HAS(err("{\"frames\": [{\"image\": \"a.png\", \"scale\": 1, \"energie\": 3, " + layers + "}]}"),
              "frames[0] (a.png): unknown field \"energie\"");
  }
  SUBCASE("confidence outside [0, 1]") {
    CHECK_HAS(err("{\"frames\": [{\"image\": \"a.png\", \"scale\": 1, \"confidence\": 1.5, " + layers + "}]}"),
              "field \"confidence\" is 1.5, not in [0, 1]");
  }
  SUBCASE("a layer missing in a frame") {
    CHECK_HAS(err(R"({"frames": [{"image": "a.png", "scale": 1, "layers": {"torso": [[0,0,0],[0,0,0]], "arm.L": [[0,0,0]]}}]})"),
              "frames[0] (a.png): field \"layers\" is missing layer 't\u00eate'");
  }
  SUBCASE("null parent") {
    CHECK_HAS(err("{\"frames\": [{\"image\": \"a.png\", \"parent\": null, \"scale\": 1, " + layers + "}]}"),
              "field \"parent\" must be a string, not null");
  }
  SUBCASE("write refuses a non-finite energy and leaves no file") {
    std::vector<PoseFrame> frames(1);
    frames[0].image = "a.png";
    frames[0].pose = Pose::reference(p);
    frames[0].energy = std::numeric_limits<double>::infinity();
    const std::string out = (pose_tmp() / "never.json").string();
    CHECK_HAS(error_of([&] { write_poses(out, p, frames); }), "not finite");
    CHECK(!fs::exists(out));
  }
}

TEST_CASE("pose_io: track points and tracks.json") {
  const Puppet p = test_puppet();
  const fs::path file = pose_tmp() / "points.json";
  SUBCASE("read") {
    write_text(file, R"({"points": [{"layer": "arm.L", "at": [70, 41.5]}, {"layer": "t\u00eate", "at": [50, 20]}]})");
    const std::vector<TrackPoint> pts = read_track_points(file.string(), p);
    REQUIRE(pts.size() == 2);
    CHECK(pts[0].layer == 1);
    CHECK(pts[0].at == Vec2d(70, 41.5));
    CHECK(pts[1].layer == 2);
  }
  SUBCASE("errors") {
    auto err = [&](const std::string& text) {
      write_text(file, text);
      const std::string m = error_of([&] { read_track_points(file.string(), p); });
      CHECK_HAS(m, file.string());
      return m;
    };
    CHECK_HAS(err(R"({"points": []})"), "no points");
    CHECK_HAS(err(R"({"pts": []})"), "unknown field \"pts\"");
    CHECK_HAS(err(R"({"points": [{"layer": "leg", "at": [1, 2]}]})"), "points[0]: unknown layer 'leg'");
    CHECK_HAS(err(R"({"points": [{"layer": "torso", "at": [1e308, 2]}]})"), "outside the 100x80 reference frame");
    CHECK_HAS(err(R"({"points": [{"layer": "torso", "at": null}]})"), "field \"at\" must be [x, y] (two numbers), not null");
    CHECK_HAS(err(R"({"points": [{"layer": null, "at": [1, 2]}]})"), "field \"layer\" must be a string, not null");
    CHECK_HAS(err(R"({"points": [{"layer": "torso"}]})"), "points[0]: missing field \"at\"");
  }
  SUBCASE("tracks.json round trip") {
    std::vector<TrackFrame> frames(2);
    frames[0].image = "walk_01.png";
    frames[0].points = {Vec2d(1.25, 2), Vec2d(3, 4)};
    frames[1].image = "walk_02.png";
    frames[1].points = {Vec2d(-1.0 / 3.0, 1e-7), Vec2d(5, 6)};
    const std::string out = (pose_tmp() / "tracks.json").string();
    write_tracks(out, frames);
    const std::vector<TrackFrame> back = read_tracks(out);
    REQUIRE(back.size() == 2);
    CHECK(back[1].image == "walk_02.png");
    CHECK(back[1].points == frames[1].points);
    const json j = json::parse(read_text(out));
    CHECK(j["frames"][0]["points"][0] == json::array({1.25, 2.0}));
  }
}

