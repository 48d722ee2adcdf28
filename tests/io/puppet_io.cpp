// Tests of io/puppet_io.hpp: the puppet folder of docs/method.md §10 — reading, every
// validation (one-line messages naming the file and the problem), the
// read→save→read round trip, atomic saving, and a fuzz test: no byte string
// makes read_puppet crash, hang, or throw anything but lpuppet::Error.
#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <lpuppet/io/puppet_io.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <string>

namespace fs = std::filesystem;
using namespace lpuppet;
using nlohmann::json;

namespace {

fs::path puppet_tmp() {
  static const fs::path dir = [] {
    const fs::path d = fs::path(LPUPPET_TEST_TMP) / "puppet_io";
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

constexpr int W = 80, H = 60;

void write_text(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
}

/// The layer PNGs of the test puppet (80x60): a torso rectangle, a head disc
/// touching it from above, an arm touching it on the right, plus a
/// semi-transparent pixel and a transparent coloured one to check alpha is kept.
void write_pngs(const fs::path& dir) {
  fs::create_directories(dir);
  cv::Mat torso(H, W, CV_8UC4, cv::Scalar(0, 0, 0, 0));
  cv::rectangle(torso, cv::Point(30, 25), cv::Point(49, 54), cv::Scalar(200, 40, 10, 255), cv::FILLED);
  torso.at<cv::Vec4b>(25, 30) = cv::Vec4b(1, 2, 3, 200);
  torso.at<cv::Vec4b>(0, 0) = cv::Vec4b(9, 8, 7, 0);
  cv::Mat head(H, W, CV_8UC4, cv::Scalar(0, 0, 0, 0));
  cv::circle(head, cv::Point(40, 14), 10, cv::Scalar(120, 180, 250, 255), cv::FILLED);
  head.at<cv::Vec4b>(2, 40) = cv::Vec4b(5, 5, 5, 77);
  cv::Mat arm(H, W, CV_8UC4, cv::Scalar(0, 0, 0, 0));
  cv::rectangle(arm, cv::Point(50, 28), cv::Point(64, 33), cv::Scalar(30, 200, 30, 255), cv::FILLED);
  REQUIRE(cv::imwrite((dir / "torso.png").string(), torso));
  REQUIRE(cv::imwrite((dir / "head.png").string(), head));
  REQUIRE(cv::imwrite((dir / "arm_L.png").string(), arm));
}

/// A valid puppet.json (the head's name spelled with a \u escape).
const std::string kValid = R"({
  "layers": [
    {"name": "torso", "image": "torso.png", "depth": 3, "parent": "",
     "handles": [[38, 30], [40, 50]]},
    {"name": "h\u0065ad", "image": "head.png", "depth": 1, "parent": "torso",
     "handles": [[40, 12.5]],
     "joints": [{"at": [40, 24.5], "type": "hinge"}]},
    {"name": "arm.L", "image": "arm_L.png", "depth": 2, "parent": "torso",
     "handles": [[52, 30], [62, 31]],
     "joints": [{"at": [50, 30], "type": "welded"}]}
  ]
})";

json valid_json() { return json::parse(kValid); }

/// A fresh puppet folder with the test PNGs and the given puppet.json text.
fs::path make_puppet(const std::string& name, const std::string& text) {
  const fs::path dir = puppet_tmp() / name;
  fs::remove_all(dir);
  write_pngs(dir);
  write_text(dir / "puppet.json", text);
  return dir;
}
fs::path make_puppet(const std::string& name, const json& j) { return make_puppet(name, j.dump(1)); }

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

/// The message read_puppet gives for puppet.json `j`, checked to name puppet.json.
std::string json_error(const json& j) {
  const fs::path dir = make_puppet("bad", j);
  const std::string m = error_of([&] { read_puppet(dir.string()); });
  CHECK_MESSAGE(has(m, (dir / "puppet.json").string()), m);
  return m;
}
std::string text_error(const std::string& text) {
  const fs::path dir = make_puppet("bad", text);
  const std::string m = error_of([&] { read_puppet(dir.string()); });
  CHECK_MESSAGE(has(m, (dir / "puppet.json").string()), m);
  return m;
}

#define CHECK_HAS(message, part) CHECK_MESSAGE(has(message, part), message)

}  // namespace

TEST_CASE("puppet_io: read_puppet reads the docs/method.md §10 format") {
  const fs::path dir = make_puppet("valid", kValid);
  const Puppet p = read_puppet(dir.string());
  CHECK(p.width == W);
  CHECK(p.height == H);
  REQUIRE(p.layer_count() == 3);
  const Layer& torso = p.layers[0];
  const Layer& head = p.layers[1];
  const Layer& arm = p.layers[2];
  CHECK(torso.name == "torso");
  CHECK(head.name == "head");  // from "h\u0065ad"
  CHECK(arm.name == "arm.L");
  CHECK(p.find_layer("arm.L") == 2);
  CHECK(torso.parent == -1);
  CHECK(head.parent == 0);
  CHECK(arm.parent == 0);
  CHECK(p.root() == 0);
  CHECK(torso.depth == 3);
  CHECK(head.depth == 1);
  CHECK(head.image == "head.png");
  REQUIRE(torso.handle_count() == 2);
  CHECK(torso.handles[1] == Vec2d(40, 50));
  CHECK(head.handles[0] == Vec2d(40, 12.5));
  CHECK(torso.joints.empty());
  REQUIRE(head.joints.size() == 1);
  CHECK(head.joints[0].at == Vec2d(40, 24.5));
  CHECK(head.joints[0].type == JointType::hinge);
  CHECK(arm.joints[0].type == JointType::welded);
  // Pixels: RGB in [0, 1] from BGR, alpha as is, textured = opaque.
  CHECK(torso.texture.channels == 3);
  CHECK(torso.texture(35, 40, 0) == doctest::Approx(10.0 / 255));
  CHECK(torso.texture(35, 40, 2) == doctest::Approx(200.0 / 255));
  CHECK(torso.alpha(35, 40) == 255);
  CHECK(torso.alpha(30, 25) == 200);
  CHECK(torso.alpha(10, 10) == 0);
  CHECK(torso.textured(35, 40) == 255);
  CHECK(torso.textured(10, 10) == 0);
  CHECK(head.alpha(40, 2) == 77);
  CHECK(head.textured(40, 2) == 0);
  CHECK(p.centroid.x() > 30);
  CHECK(p.centroid.x() < 60);
  CHECK(torso.mesh.vertex_count() == 0);  // not meshed: that is build_puppet's work
}

TEST_CASE("puppet_io: the folder and puppet.json") {
  SUBCASE("folder not found") {
    const std::string d = (puppet_tmp() / "nowhere").string();
    const std::string m = error_of([&] { read_puppet(d); });
    CHECK_HAS(m, d);
    CHECK_HAS(m, "puppet folder not found");
  }
  SUBCASE("a file is not a folder") {
    const fs::path f = puppet_tmp() / "plain_file";
    write_text(f, "x");
    CHECK_HAS(error_of([&] { read_puppet(f.string()); }), "not a folder");
  }
  SUBCASE("puppet.json missing") {
    const fs::path dir = puppet_tmp() / "no_json";
    write_pngs(dir);
    const std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "puppet.json").string());
    CHECK_HAS(m, "file not found");
  }
  SUBCASE("truncated JSON: nlohmann's position") {
    const std::string text = kValid;
    const std::string m = text_error(text.substr(0, 100));
    CHECK_HAS(m, "invalid JSON");
    CHECK_HAS(m, "(byte 101)");
  }
  SUBCASE("not JSON at all") { CHECK_HAS(text_error("layers: [torso]"), "invalid JSON"); }
  SUBCASE("empty file") { CHECK_HAS(text_error(""), "empty file"); }
  SUBCASE("invalid UTF-8") {
    const std::string m = text_error("{\"layers\": [\"\xff\"]}");
    CHECK_HAS(m, "invalid JSON");
    CHECK_HAS(m, "\\xff");  // the raw byte is shown escaped
  }
  SUBCASE("number overflow") { CHECK_HAS(text_error("{\"layers\": [1e999]}"), "invalid JSON"); }
  SUBCASE("duplicate key") {
    std::string text = kValid;
    text.replace(text.find("\"depth\": 3"), 10, "\"depth\": 3, \"depth\": 4");
    CHECK_HAS(text_error(text), "duplicate field \"depth\"");
  }
  SUBCASE("nested too deeply") { CHECK_HAS(text_error(std::string(100000, '[')), "nested more than 64 levels"); }
  SUBCASE("huge file") {
    std::string text = kValid;
    text += std::string((16u << 20) + 1 - text.size(), ' ');
    const std::string m = text_error(text);
    CHECK_HAS(m, "file too large");
    CHECK_HAS(m, "16 MiB");
  }
  SUBCASE("top level not an object") { CHECK_HAS(text_error("[1, 2]"), "top level must be a JSON object"); }
  SUBCASE("missing layers") { CHECK_HAS(text_error("{}"), "missing field \"layers\""); }
  SUBCASE("unknown top-level field") {
    json j = valid_json();
    j["version"] = 2;
    CHECK_HAS(json_error(j), "unknown field \"version\"");
  }
  SUBCASE("layers not an array") { CHECK_HAS(text_error("{\"layers\": null}"), "field \"layers\" must be an array, not null"); }
  SUBCASE("empty layer list") { CHECK_HAS(text_error("{\"layers\": []}"), "no layers"); }
  SUBCASE("too many layers") {
    json j = valid_json();
    for (int i = 0; i < 300; ++i) {
      json l = j["layers"][2];
      l["name"] = "extra" + std::to_string(i);
      l["image"] = "extra" + std::to_string(i) + ".png";
      j["layers"].push_back(l);
    }
    CHECK_HAS(json_error(j), "too many layers");
  }
}

TEST_CASE("puppet_io: layer fields") {
  json j = valid_json();
  SUBCASE("a layer that is not an object") {
    j["layers"][1] = "head";
    CHECK_HAS(json_error(j), "layers[1]: a layer must be an object, not a string");
  }
  SUBCASE("missing name") {
    j["layers"][1].erase("name");
    CHECK_HAS(json_error(j), "layers[1]: missing field \"name\"");
  }
  SUBCASE("null name") {
    j["layers"][1]["name"] = nullptr;
    CHECK_HAS(json_error(j), "layers[1]: field \"name\" must be a string, not null");
  }
  SUBCASE("empty name") {
    j["layers"][1]["name"] = "";
    CHECK_HAS(json_error(j), "field \"name\" is empty");
  }
  SUBCASE("control character in a name") {
    j["layers"][1]["name"] = std::string("he\nad");
    CHECK_HAS(json_error(j), "control characters");
  }
  SUBCASE("unknown field") {
    j["layers"][1]["handels"] = j["layers"][1]["handles"];
    CHECK_HAS(json_error(j), "layer 'head': unknown field \"handels\"");
  }
  SUBCASE("missing field") {
    j["layers"][1].erase("depth");
    CHECK_HAS(json_error(j), "layer 'head': missing field \"depth\"");
    j = valid_json();
    j["layers"][1].erase("parent");
    CHECK_HAS(json_error(j), "layer 'head': missing field \"parent\"");
    j = valid_json();
    j["layers"][1].erase("handles");
    CHECK_HAS(json_error(j), "layer 'head': missing field \"handles\"");
    j = valid_json();
    j["layers"][1].erase("image");
    CHECK_HAS(json_error(j), "layer 'head': missing field \"image\"");
  }
  SUBCASE("wrong types") {
    j["layers"][1]["depth"] = "1";
    CHECK_HAS(json_error(j), "layer 'head': field \"depth\" must be an integer, not a string");
    j = valid_json();
    j["layers"][1]["depth"] = 1.5;
    CHECK_HAS(json_error(j), "field \"depth\" must be an integer");
    j = valid_json();
    j["layers"][1]["parent"] = nullptr;
    CHECK_HAS(json_error(j), "layer 'head': field \"parent\" must be a string, not null");
    j = valid_json();
    j["layers"][1]["image"] = 3;
    CHECK_HAS(json_error(j), "field \"image\" must be a string, not a number");
    j = valid_json();
    j["layers"][1]["handles"] = json::object();
    CHECK_HAS(json_error(j), "field \"handles\" must be an array of [x, y] points, not an object");
    j = valid_json();
    j["layers"][1]["handles"][0] = json::array({40});
    CHECK_HAS(json_error(j), "handles[0] must be [x, y] (two numbers)");
    j = valid_json();
    j["layers"][1]["handles"][0] = json::array({40, nullptr});
    CHECK_HAS(json_error(j), "handles[0] must be [x, y] (two numbers)");
    j = valid_json();
    j["layers"][1]["handles"][0] = json::array({true, 12});
    CHECK_HAS(json_error(j), "handles[0] must be [x, y]");
    j = valid_json();
    j["layers"][1]["joints"] = "hinge";
    CHECK_HAS(json_error(j), "field \"joints\" must be an array");
    j = valid_json();
    j["layers"][1]["joints"][0]["at"] = nullptr;
    CHECK_HAS(json_error(j), "layer 'head': joints[0]: field \"at\" must be [x, y] (two numbers), not null");
    j = valid_json();
    j["layers"][1]["joints"][0] = 1;
    CHECK_HAS(json_error(j), "joints[0]: a joint must be an object, not a number");
  }
  SUBCASE("absurd depth") {
    j["layers"][1]["depth"] = 1e308;
    CHECK_HAS(json_error(j), "field \"depth\" is 1e+308, out of range");
    j["layers"][1]["depth"] = 1000001;
    CHECK_HAS(json_error(j), "out of range");
    j["layers"][1]["depth"] = -1000000;  // the bound itself is fine
    CHECK(read_puppet(make_puppet("deep", j).string()).layers[1].depth == -1000000);
    j["layers"][1]["depth"] = 2.0;  // an integral float is an integer
    CHECK(read_puppet(make_puppet("deep", j).string()).layers[1].depth == 2);
  }
  SUBCASE("duplicate layer names") {
    j["layers"][2]["name"] = "head";
    CHECK_HAS(json_error(j), "duplicate layer name 'head' (layers[1] and layers[2])");
  }
  SUBCASE("two layers share an image") {
    j["layers"][2]["image"] = "HEAD.png";
    CHECK_HAS(json_error(j), "use the same image");
  }
  SUBCASE("image not a plain relative file name") {
    for (const char* bad : {"/etc/passwd", "../head.png", "..", "sub/head.png", "sub\\head.png", "", "C:head.png",
                            "puppet.json"}) {
      j["layers"][1]["image"] = bad;
      CHECK_HAS(json_error(j), "field \"image\" must be a plain file name");
    }
    j["layers"][1]["image"] = std::string("head.png\0x", 10);
    CHECK_HAS(json_error(j), "plain file name");
  }
  SUBCASE("unknown joint type, unknown joint field, missing joint type") {
    j["layers"][1]["joints"][0]["type"] = "ball";
    CHECK_HAS(json_error(j), "layer 'head': joints[0]: unknown joint type \"ball\"");
    j = valid_json();
    j["layers"][1]["joints"][0]["typ"] = "hinge";
    CHECK_HAS(json_error(j), "joints[0]: unknown field \"typ\"");
    j = valid_json();
    j["layers"][1]["joints"][0].erase("type");
    CHECK_HAS(json_error(j), "joints[0]: missing field \"type\"");
  }
  SUBCASE("long and strange names are shown safely") {
    j["layers"][1]["name"] = std::string(500, 'x');
    j["layers"][1]["bogus"] = 1;
    const std::string m = json_error(j);
    CHECK_HAS(m, "unknown field \"bogus\"");
    CHECK(m.size() < 300);
  }
}

TEST_CASE("puppet_io: the tree of parents") {
  json j = valid_json();
  SUBCASE("unknown parent") {
    j["layers"][1]["parent"] = "torsoo";
    CHECK_HAS(json_error(j), "layer 'head': unknown parent 'torsoo'");
  }
  SUBCASE("self parent") {
    j["layers"][1]["parent"] = "head";
    CHECK_HAS(json_error(j), "layer 'head': is its own parent");
  }
  SUBCASE("no root") {
    j["layers"][0]["parent"] = "head";
    CHECK_HAS(json_error(j), "no root layer");
  }
  SUBCASE("more than one root") {
    j["layers"][2]["parent"] = "";
    j["layers"][2].erase("joints");
    CHECK_HAS(json_error(j), "more than one root layer ('torso' and 'arm.L'");
  }
  SUBCASE("cycle") {
    j["layers"][1]["parent"] = "arm.L";
    j["layers"][2]["parent"] = "head";
    const std::string m = json_error(j);
    CHECK_HAS(m, "the parents form a cycle");
    CHECK_MESSAGE((has(m, "'head' -> 'arm.L' -> 'head'") || has(m, "'arm.L' -> 'head' -> 'arm.L'")), m);
  }
  SUBCASE("root with joints") {
    j["layers"][0]["joints"] = json::array({{{"at", {40, 25}}, {"type", "hinge"}}});
    CHECK_HAS(json_error(j), "layer 'torso': is the root (parent \"\") but has joints");
  }
  SUBCASE("a root with an empty joint list and a child without joints are fine") {
    j["layers"][0]["joints"] = json::array();
    j["layers"][2].erase("joints");
    CHECK(read_puppet(make_puppet("ok", j).string()).layers[2].joints.empty());
  }
}

TEST_CASE("puppet_io: images") {
  json j = valid_json();
  SUBCASE("PNG missing") {
    j["layers"][1]["image"] = "hed.png";
    const fs::path dir = make_puppet("bad", j);
    const std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "hed.png").string());
    CHECK_HAS(m, "layer 'head': file not found");
  }
  SUBCASE("PNG not an image") {
    const fs::path dir = make_puppet("bad", j);
    write_text(dir / "head.png", "GIF89a but not really");
    const std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "head.png").string());
    CHECK_HAS(m, "layer 'head': not an image (cannot be decoded)");
  }
  SUBCASE("PNGs of different sizes") {
    const fs::path dir = make_puppet("bad", j);
    REQUIRE(cv::imwrite((dir / "arm_L.png").string(), cv::Mat(50, 70, CV_8UC4, cv::Scalar(1, 1, 1, 255))));
    const std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "arm_L.png").string());
    CHECK_HAS(m, "image is 70x50 but torso.png (layer 'torso') is 80x60");
  }
  SUBCASE("a layer with no opaque pixel") {
    const fs::path dir = make_puppet("bad", j);
    cv::Mat faint(H, W, CV_8UC4, cv::Scalar(255, 255, 255, 127));
    REQUIRE(cv::imwrite((dir / "head.png").string(), faint));
    const std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "head.png").string());
    CHECK_HAS(m, "layer 'head' has no opaque pixel");
  }
  SUBCASE("layer images too small, or claiming a giant size (refused from the header, before decoding)") {
    const fs::path dir = make_puppet("bad", j);
    for (const char* name : {"torso.png", "head.png", "arm_L.png"})
      REQUIRE(cv::imwrite((dir / name).string(), cv::Mat(3, 3, CV_8UC4, cv::Scalar(1, 1, 1, 255))));
    std::string m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "torso.png").string());
    CHECK_HAS(m, "image is 3x3 px, too small for a puppet");
    const unsigned char head[] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n', 0, 0, 0, 13, 'I', 'H', 'D', 'R',
                                  0, 0, 0x3e, 0x80, 0, 0, 0x3e, 0x80, 8, 6, 0, 0, 0};  // 16000 x 16000, no pixels
    std::ofstream((dir / "torso.png").string(), std::ios::binary).write(reinterpret_cast<const char*>(head), sizeof head);
    m = error_of([&] { read_puppet(dir.string()); });
    CHECK_HAS(m, (dir / "torso.png").string());
    CHECK_HAS(m, "image is 16000x16000 px; a puppet is at most 4.2 million pixels");
  }
  SUBCASE("an RGB PNG is fully opaque") {
    const fs::path dir = make_puppet("rgb", j);
    cv::Mat rgb(H, W, CV_8UC3, cv::Scalar(10, 20, 30));
    REQUIRE(cv::imwrite((dir / "torso.png").string(), rgb));
    const Puppet p = read_puppet(dir.string());
    CHECK(p.layers[0].alpha(0, 0) == 255);
  }
}

TEST_CASE("puppet_io: handles and joints against the pixels") {
  json j = valid_json();
  SUBCASE("no handle") {
    j["layers"][1]["handles"] = json::array();
    CHECK_HAS(json_error(j), "layer 'head': no handles");
  }
  SUBCASE("handle outside the image") {
    j["layers"][1]["handles"][0] = {500, 20};
    CHECK_HAS(json_error(j), "layer 'head': handle 0 at (500, 20) is outside the 80x60 image");
    j["layers"][1]["handles"][0] = {1e308, -1e308};
    CHECK_HAS(json_error(j), "handle 0 at (1e+308, -1e+308) is outside");
    j["layers"][1]["handles"][0] = {40, -0.6};
    CHECK_HAS(json_error(j), "is outside");
    j["layers"][1]["handles"][0] = {79.5, 10};
    CHECK_HAS(json_error(j), "is outside");
  }
  SUBCASE("handle on a transparent pixel") {
    j["layers"][1]["handles"][0] = {10, 10};
    CHECK_HAS(json_error(j), "layer 'head': handle 0 at (10, 10) is not on an opaque pixel of head.png (alpha 0");
    j["layers"][1]["handles"][0] = {40, 2};  // alpha 77
    CHECK_HAS(json_error(j), "alpha 77 < 128");
    j["layers"][1]["handles"][0] = {40.4, 5.6};  // nearest pixel centre (40, 6): opaque
    CHECK(read_puppet(make_puppet("ok", j).string()).layers[1].handles[0] == Vec2d(40.4, 5.6));
  }
  SUBCASE("coinciding handles") {
    j["layers"][0]["handles"][1] = {38.5, 30.5};
    CHECK_HAS(json_error(j), "layer 'torso': handles 0 and 1 coincide");
  }
  SUBCASE("joint too far from its parent") {
    j["layers"][1]["joints"][0]["at"] = {40, 20};  // inside the head, 5 px above the torso
    CHECK_HAS(json_error(j),
              "layer 'head': joint 0 at (40, 20) is more than 3 px from every opaque pixel of its parent 'torso' (torso.png)");
  }
  SUBCASE("joint too far from its own layer") {
    j["layers"][2]["joints"][0]["at"] = {45, 30};  // inside the torso, 5 px left of the arm
    CHECK_HAS(json_error(j), "layer 'arm.L': joint 0 at (45, 30) is more than 3 px from every opaque pixel of its own layer");
    j["layers"][2]["joints"][0]["at"] = {1e308, 1e308};
    CHECK_HAS(json_error(j), "is more than 3 px");
  }
  SUBCASE("a joint exactly 3 px away is fine") {
    j["layers"][1]["joints"][0]["at"] = {40, 27};  // 3 px below the head's lowest pixel (40, 24)
    CHECK(read_puppet(make_puppet("ok", j).string()).layers[1].joints[0].at == Vec2d(40, 27));
  }
}

TEST_CASE("puppet_io: read -> save -> read round trip") {
  const fs::path src = make_puppet("rt_src", kValid);
  Puppet a = read_puppet(src.string());
  const fs::path out = puppet_tmp() / "rt_out" / "puppet";
  fs::remove_all(out.parent_path());
  save_puppet(a, out.string());
  REQUIRE(fs::exists(out / "puppet.json"));
  const Puppet b = read_puppet(out.string());
  REQUIRE(b.layer_count() == a.layer_count());
  CHECK(b.width == a.width);
  CHECK(b.height == a.height);
  for (int i = 0; i < a.layer_count(); ++i) {
    const Layer &la = a.layers[i], &lb = b.layers[i];
    CHECK(lb.name == la.name);
    CHECK(lb.image == la.image);
    CHECK(lb.depth == la.depth);
    CHECK(lb.parent == la.parent);
    CHECK(lb.handles == la.handles);
    REQUIRE(lb.joints.size() == la.joints.size());
    for (std::size_t k = 0; k < la.joints.size(); ++k) {
      CHECK(lb.joints[k].at == la.joints[k].at);
      CHECK(lb.joints[k].type == la.joints[k].type);
    }
    CHECK(lb.texture.data == la.texture.data);
    CHECK(lb.alpha.data == la.alpha.data);
    CHECK(lb.textured.data == la.textured.data);
  }
  CHECK(b.centroid == a.centroid);
  // The written JSON is the format of docs/method.md §10, with the names as they are.
  const json j = json::parse(std::ifstream(out / "puppet.json"));
  CHECK(j["layers"][2]["name"] == "arm.L");
  CHECK(j["layers"][1]["parent"] == "torso");
  CHECK(j["layers"][0]["parent"] == "");
  CHECK(j["layers"][2]["joints"][0]["type"] == "welded");
  CHECK(!j["layers"][0].contains("joints"));

  SUBCASE("texture completion: textured pixels are written opaque") {
    a.layers[1].textured(40, 27) = 255;  // below the head, where completion found texture
    a.layers[1].texture(40, 27, 0) = 1.0f;
    save_puppet(a, out.string());  // replaces the puppet folder
    const Puppet c = read_puppet(out.string());
    CHECK(c.layers[1].alpha(40, 27) == 255);
    CHECK(c.layers[1].texture(40, 27, 0) == 1.0f);
    CHECK(c.layers[1].alpha(40, 2) == 77);  // semi-transparent untextured pixels kept
  }
  SUBCASE("a failed save leaves the old folder and no temporaries") {
    Puppet bad = a;
    bad.layers[2].name = "head";  // duplicate
    CHECK_HAS(error_of([&] { save_puppet(bad, out.string()); }), "duplicate layer name");
    bad = a;
    bad.layers[1].name = std::string("\xff\xfe");  // not UTF-8: JSON cannot hold it
    CHECK_HAS(error_of([&] { save_puppet(bad, out.string()); }), "cannot write");
    bad = a;
    bad.layers[1].texture = ImageF(3, 3, 3);
    CHECK_HAS(error_of([&] { save_puppet(bad, out.string()); }), "cannot write");
    bad = a;
    bad.layers[0].joints.push_back(Joint{});
    CHECK_HAS(error_of([&] { save_puppet(bad, out.string()); }), "root layer has joints");
    CHECK(read_puppet(out.string()).layers[1].name == "head");
    for (const auto& e : fs::directory_iterator(out.parent_path())) CHECK(e.path().filename() == "puppet");
  }
  SUBCASE("save refuses to replace a folder that is not a puppet") {
    const fs::path other = puppet_tmp() / "rt_other";
    fs::create_directories(other);
    write_text(other / "precious.txt", "keep me");
    const std::string m = error_of([&] { save_puppet(a, other.string()); });
    CHECK_HAS(m, "not a puppet");
    CHECK(fs::exists(other / "precious.txt"));
  }
  SUBCASE("save into the folder it was read from, with a trailing slash") {
    save_puppet(a, src.string() + "/");
    CHECK(read_puppet(src.string()).layers[2].name == "arm.L");
  }
}

TEST_CASE("puppet_io: load_puppet meshes the layers") {
  const fs::path dir = make_puppet("load", kValid);
  const Puppet p = load_puppet(dir.string());
  for (const Layer& l : p.layers) {
    CHECK(l.mesh.vertex_count() > 0);
    CHECK(l.weights.rows() == l.mesh.vertex_count());
  }
}

TEST_CASE("puppet_io: fuzz — any byte string loads or throws lpuppet::Error") {
  const fs::path dir = make_puppet("fuzz", kValid);
  const std::string valid = kValid;
  const std::string json_chars = "{}[]\",:0123456789.eE+-tfnul \\/\nabcdehinoprstuvwxyz";
  std::mt19937 rng(20240607);
  auto pick = [&](std::size_t n) { return static_cast<std::size_t>(rng() % n); };
  int loaded = 0, refused = 0, unmeshed = 0;
  for (int c = 0; c < 2000; ++c) {
    std::string text;
    switch (c % 4) {
      case 0: {  // random bytes, or random JSON-ish characters
        const std::size_t n = pick(300);
        for (std::size_t i = 0; i < n; ++i)
          text += c % 8 == 0 ? static_cast<char>(rng() & 0xff) : json_chars[pick(json_chars.size())];
        break;
      }
      case 1: text = valid.substr(0, pick(valid.size() + 1)); break;  // truncation
      case 2: {  // one byte replaced
        text = valid;
        text[pick(text.size())] = c % 8 == 2 ? static_cast<char>(rng() & 0xff) : json_chars[pick(json_chars.size())];
        break;
      }
      default: {  // one byte inserted or deleted
        text = valid;
        const std::size_t at = pick(text.size());
        if (rng() % 2) text.insert(at, 1, json_chars[pick(json_chars.size())]);
        else text.erase(at, 1);
      }
    }
    write_text(dir / "puppet.json", text);
    try {
      const Puppet p = read_puppet(dir.string());
      CHECK(p.layer_count() >= 1);
      ++loaded;
      try {
        load_puppet(dir.string());  // what reads also meshes, or throws lpuppet::Error
      } catch (const Error&) {
        ++unmeshed;
      }
    } catch (const Error& e) {
      CHECK(std::string(e.what()).find('\n') == std::string::npos);  // one line
      ++refused;
    } catch (const std::exception& e) {
      FAIL_CHECK("case " << c << ": not an lpuppet::Error: " << e.what());
    } catch (...) {
      FAIL_CHECK("case " << c << ": unknown exception");
    }
  }
  CHECK(loaded + refused == 2000);
  CHECK(loaded > 20);   // mutations in digits and spaces still load
  CHECK(refused > 1000);
  MESSAGE("fuzz: " << loaded << " loaded (" << unmeshed << " of them not meshed), " << refused << " refused");
}
