// Our Levenberg–Marquardt against Ceres on identical problems from identical
// starts: the NIST StRD set, and (below) a dense registration of a generated
// 7-layer puppet; plus the colour term's residual+Jacobian throughput.
// Usage: bench_solver [--quick]
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <lpuppet/energy/color.hpp>
#include <lpuppet/energy/joint.hpp>
#include <lpuppet/solve/levenberg_marquardt.hpp>
#include <lpuppet/synth/characters.hpp>
#include <lpuppet/synth/ground_truth.hpp>
#include <lpuppet/synth/posing.hpp>
#include <random>
#include <string>
#include <vector>
#include <memory>
#include <array>

#include "support/nist.hpp"
#include "timing.hpp"
#ifdef LPUPPET_WITH_CERES
#include <ceres/ceres.h>
namespace ceres {
// lpuppet's templated code branches on value_of(s); found by argument-dependent lookup.
template <class T, int N>
double value_of(const Jet<T, N>& j) {
  return lpuppet::value_of(j.a);
}
}  // namespace ceres
#endif

using namespace lpuppet;

namespace {

struct Outcome {
  double seconds = 0, cost = 0, digits = 0;
  int iterations = 0;
};

template <class Model>
Outcome ours(const test::NistProblem& p, const std::vector<double>& start, int reps) {
  Outcome o;
  std::vector<double> b;
  o.seconds = bench::median_seconds(reps, [&] {
    b = start;
    Problem problem;
    for (std::size_t i = 0; i < p.x.size(); ++i)
      problem.add_residual_block(make_autodiff<1, Model::kParameters>(Model{p.x[i], p.y[i]}), nullptr, b.data());
    SolverOptions opt;
    opt.max_iterations = 10000;
    opt.function_tolerance = opt.gradient_tolerance = opt.parameter_tolerance = std::numeric_limits<double>::epsilon();
    const SolverSummary s = solve(opt, problem);
    o.cost = s.final_cost;
    o.iterations = s.iterations;
  });
  o.digits = 16;
  for (std::size_t k = 0; k < b.size(); ++k) o.digits = std::min(o.digits, test::matching_digits(b[k], p.certified[k]));
  return o;
}

#ifdef LPUPPET_WITH_CERES
template <class Model>
Outcome ceres_solve(const test::NistProblem& p, const std::vector<double>& start, int reps) {
  Outcome o;
  std::vector<double> b;
  o.seconds = bench::median_seconds(reps, [&] {
    b = start;
    ceres::Problem problem;
    for (std::size_t i = 0; i < p.x.size(); ++i)
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<Model, 1, Model::kParameters>(new Model{p.x[i], p.y[i]}),
                               nullptr, b.data());
    ceres::Solver::Options opt;  // as Ceres' own NIST example
    opt.max_num_iterations = 10000;
    opt.function_tolerance = opt.gradient_tolerance = opt.parameter_tolerance = std::numeric_limits<double>::epsilon();
    opt.linear_solver_type = ceres::DENSE_QR;
    opt.logging_type = ceres::SILENT;
    ceres::Solver::Summary s;
    ceres::Solve(opt, &problem, &s);
    o.cost = s.final_cost;
    o.iterations = static_cast<int>(s.iterations.size());
  });
  o.digits = 16;
  for (std::size_t k = 0; k < b.size(); ++k) o.digits = std::min(o.digits, test::matching_digits(b[k], p.certified[k]));
  return o;
}
#endif

double total_ours = 0, total_ceres = 0;

template <class Model>
void nist_row(const char* name, int reps) {
  const std::string path = std::string(LPUPPET_SHARED_DATA) + "/nist/" + name + ".dat";
  if (!std::filesystem::exists(path)) {
    std::printf("| %s | (data absent) |\n", name);
    return;
  }
  const test::NistProblem p = test::read_nist(path, name);
  for (int start = 1; start <= 2; ++start) {
    const std::vector<double>& s = start == 1 ? p.start1 : p.start2;
    const Outcome a = ours<Model>(p, s, reps);
    total_ours += a.seconds;
#ifdef LPUPPET_WITH_CERES
    const Outcome c = ceres_solve<Model>(p, s, reps);
    total_ceres += c.seconds;
    const double rel = std::abs(a.cost - c.cost) / std::max(1e-300, std::abs(c.cost));
    std::printf("| %s | %d | %.1f | %.1f | %d | %d | %.10g | %.10g | %.1e | %.1f | %.1f | %.2f |\n", name, start,
                a.digits, c.digits, a.iterations, c.iterations, a.cost, c.cost, rel, a.seconds * 1e6, c.seconds * 1e6,
                a.seconds / c.seconds);
#else
    std::printf("| %s | %d | %.1f | - | %d | - | %.10g | - | - | %.1f | - | - |\n", name, start, a.digits,
                a.iterations, a.cost, a.seconds * 1e6);
#endif
  }
}

// ---- dense registration of a 7-layer puppet ---------------------------------

// A joint residual as one functor over two layers' parameters (parent, child).
struct JointFunctor {
  JointElement element;
  std::array<SkinnedPoint, 2> points;
  const std::vector<Vec2d>* parent_handles;
  const std::vector<Vec2d>* child_handles;
  template <class T>
  bool operator()(const T* parent, const T* child, T* r) const {
    const Eigen::Matrix<T, 3, 1> a = skinned_pose<T>(points[0], *parent_handles, parent);
    const Eigen::Matrix<T, 3, 1> b = skinned_pose<T>(points[1], *child_handles, child);
    const T q[6] = {a[0], a[1], a[2], b[0], b[1], b[2]};
    return element(q, r);
  }
};

struct Registration {
  Puppet puppet;
  ColorTarget target;
  std::vector<LayerColorPoints> colour;
  std::vector<std::vector<JointTerm>> joints;
  Pose start, truth;
};

Registration make_registration() {
  Registration reg;
  const GeneratedCharacter gc = make_character(CharacterKind::articulated, 4);  // 8 layers
  reg.puppet = gc.built_puppet();
  Puppet truth_model = gc.truth;
  // Seven layers: drop the last ones (leaves of the tree) if there are more.
  while (reg.puppet.layer_count() > 7) {
    reg.puppet.layers.pop_back();
    truth_model.layers.pop_back();
  }
  PoseRanges r;
  r.limb = 0.08;
  r.body_rotation = 0.05;
  r.translation = 3;
  r.scale_min = r.scale_max = 1.0;
  std::mt19937_64 rng(7);
  reg.truth = random_pose(truth_model, rng, r);
  const TruthFrame f = render_truth(truth_model, reg.truth, &reg.puppet);
  reg.target = make_color_target(f.rgb, f.alpha, 1);
  reg.start = Pose::reference(reg.puppet);
  const Rendering cur = render(reg.puppet, reg.start);
  for (int l = 0; l < reg.puppet.layer_count(); ++l) {
    const MeshLocator loc(reg.puppet.layers[l].mesh);
    reg.colour.push_back(color_points(reg.puppet, l, loc, visible_reference_pixels(reg.puppet, reg.start, l, cur, loc)));
    reg.joints.push_back(joint_terms(reg.puppet, l, 2.0 / std::max<std::size_t>(1, reg.puppet.layers[l].joints.size())));
  }
  return reg;
}

using ColorFunctor = ElementFunctor<ColorElement, 1>;

// Every colour pixel and joint as a functor: the residuals handed to both solvers.
template <class AddColor, class AddJoint>
void for_each_residual(const Registration& reg, AddColor&& add_color, AddJoint&& add_joint) {
  for (int l = 0; l < reg.puppet.layer_count(); ++l) {
    const LayerColorPoints& cp = reg.colour[l];
    const double sw = std::sqrt(2.0 * 3.0 / std::max<std::size_t>(1, cp.points.size()));
    for (std::size_t k = 0; k < cp.points.size(); ++k) {
      ColorElement e;
      e.rgb = &reg.target.rgb[0];
      e.mask = &reg.target.mask[0];
      e.colour = cp.colours[k];
      e.sqrt_weight = sw;
      add_color(l, ColorFunctor{e, {cp.points[k]}, &reg.puppet.layers[l].handles, reg.puppet.centroid});
    }
    const int parent = reg.puppet.layers[l].parent;
    for (const JointTerm& t : reg.joints[l])
      add_joint(parent, l, JointFunctor{t.element, t.points, &reg.puppet.layers[parent].handles,
                                        &reg.puppet.layers[l].handles});
  }
}

void registration_rows(bool quick) {
  const Registration reg = make_registration();
  int pixels = 0;
  for (const auto& cp : reg.colour) pixels += static_cast<int>(cp.points.size());
  int nparams = 1;
  for (const Layer& l : reg.puppet.layers) nparams += l.parameter_count();
  std::printf("\n## Dense registration of a generated %d-layer 300×400 puppet: %d colour pixels, %d parameters, "
              "all layers and the scale at once (one core)\n\n",
              reg.puppet.layer_count(), pixels, nparams);
  std::printf("| solver | residual blocks | iterations | initial cost | final cost | seconds | time ratio to Ceres |\n"
              "|---|---|---|---|---|---|---|\n");
  const int reps = quick ? 1 : 3;
  auto options = [] {
    SolverOptions o;
    o.max_iterations = 50;
    o.function_tolerance = 1e-10;
    o.parameter_tolerance = 1e-10;
    o.gradient_tolerance = 1e-12;
    return o;
  };
  // (a) ours, the same functors through AutoDiffCost.
  double ours_s = 0, ours_cost = 0;
  int ours_it = 0, ours_blocks = 0;
  double init_cost = 0;
  ours_s = bench::median_seconds(reps, [&] {
    Pose pose = reg.start;
    double scale = 1.0;
    Problem problem;
    for_each_residual(
        reg,
        [&](int l, const ColorFunctor& f) {
          problem.add_residual_block(std::make_shared<AutoDiffCost<ColorFunctor, 4, 3, 1>>(f), nullptr,
                                     pose.layers[l].data(), &scale);
        },
        [&](int parent, int child, const JointFunctor& f) {
          problem.add_residual_block(std::make_shared<AutoDiffCost<JointFunctor, 3, 3, 3>>(f), nullptr,
                                     pose.layers[parent].data(), pose.layers[child].data());
        });
    const SolverSummary s = solve(options(), problem);
    ours_cost = s.final_cost;
    init_cost = s.initial_cost;
    ours_it = s.iterations;
    ours_blocks = static_cast<int>(problem.residual_blocks().size());
  });
  // (b) ours, the production path: batched colour blocks chained through LBS.
  double batched_s = 0, batched_cost = 0;
  int batched_it = 0, batched_blocks = 0;
  batched_s = bench::median_seconds(reps, [&] {
    Pose pose = reg.start;
    double scale = 1.0;
    Problem problem;
    for (int l = 0; l < reg.puppet.layer_count(); ++l) {
      add_color_residuals(problem, reg.puppet, reg.colour[l], pose.layers[l].data(), &scale, reg.target, 3.0, 0);
      if (reg.puppet.layers[l].parent >= 0)
        add_joint_residuals(problem, reg.puppet, l, pose.layers[reg.puppet.layers[l].parent].data(),
                            pose.layers[l].data(), 1.0);
    }
    const SolverSummary s = solve(options(), problem);
    batched_cost = s.final_cost;
    batched_it = s.iterations;
    batched_blocks = static_cast<int>(problem.residual_blocks().size());
  });
#ifdef LPUPPET_WITH_CERES
  double ceres_s = 0, ceres_cost = 0;
  int ceres_it = 0, ceres_blocks = 0;
  ceres_s = bench::median_seconds(reps, [&] {
    Pose pose = reg.start;
    double scale = 1.0;
    ceres::Problem problem;
    for_each_residual(
        reg,
        [&](int l, const ColorFunctor& f) {
          problem.AddResidualBlock(new ceres::AutoDiffCostFunction<ColorFunctor, 4, 3, 1>(new ColorFunctor(f)),
                                   nullptr, pose.layers[l].data(), &scale);
        },
        [&](int parent, int child, const JointFunctor& f) {
          problem.AddResidualBlock(new ceres::AutoDiffCostFunction<JointFunctor, 3, 3, 3>(new JointFunctor(f)),
                                   nullptr, pose.layers[parent].data(), pose.layers[child].data());
        });
    ceres::Solver::Options o;
    o.max_num_iterations = 50;
    o.function_tolerance = 1e-10;
    o.parameter_tolerance = 1e-10;
    o.gradient_tolerance = 1e-12;
    o.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;
    o.num_threads = 1;
    o.logging_type = ceres::SILENT;
    ceres::Solver::Summary s;
    ceres::Solve(o, &problem, &s);
    ceres_cost = s.final_cost;
    ceres_it = static_cast<int>(s.iterations.size()) - 1;
    ceres_blocks = problem.NumResidualBlocks();
  });
  std::printf("| Ceres %s (DENSE_NORMAL_CHOLESKY), the functors | %d | %d | %.8g | %.8g | %.3f | 1.00 |\n",
              CERES_VERSION_STRING, ceres_blocks, ceres_it, init_cost, ceres_cost, ceres_s);
#else
  const double ceres_s = 0, ceres_cost = 0;
#endif
  auto ratio = [&](double t) { return ceres_s > 0 ? t / ceres_s : 0.0; };
  std::printf("| lpuppet LM, the same functors (AutoDiffCost) | %d | %d | %.8g | %.8g | %.3f | %.2f |\n", ours_blocks,
              ours_it, init_cost, ours_cost, ours_s, ratio(ours_s));
  std::printf("| lpuppet LM, batched colour blocks chained through LBS | %d | %d | %.8g | %.8g | %.3f | %.2f |\n",
              batched_blocks, batched_it, init_cost, batched_cost, batched_s, ratio(batched_s));
  if (ceres_cost > 0)
    std::printf("\nRelative final cost difference to Ceres: %.1e (same functors), %.1e (batched)\n",
                std::abs(ours_cost - ceres_cost) / ceres_cost, std::abs(batched_cost - ceres_cost) / ceres_cost);

  // ---- colour term throughput ----------------------------------------------
  std::printf("\n## Colour term: residual + Jacobian evaluation throughput (one core)\n\n"
              "| path | pixels | seconds a pass | pixels per second |\n|---|---|---|---|\n");
  Pose pose = reg.start;
  double scale = 1.0;
  Problem batched, functors;
  for (int l = 0; l < reg.puppet.layer_count(); ++l)
    add_color_residuals(batched, reg.puppet, reg.colour[l], pose.layers[l].data(), &scale, reg.target, 3.0, 0);
  for_each_residual(
      reg,
      [&](int l, const ColorFunctor& f) {
        functors.add_residual_block(std::make_shared<AutoDiffCost<ColorFunctor, 4, 3, 1>>(f), nullptr,
                                    pose.layers[l].data(), &scale);
      },
      [](int, int, const JointFunctor&) {});
  Eigen::VectorXd r;
  std::vector<double> J;
  double c = 0;
  const double tb = bench::median_seconds(quick ? 3 : 11, [&] { batched.evaluate(r, &J, c); });
  const double tf = bench::median_seconds(quick ? 3 : 11, [&] { functors.evaluate(r, &J, c); });
  std::printf("| batched, chained through LBS | %d | %.4f | %.3g |\n", pixels, tb, pixels / tb);
  std::printf("| a functor a pixel (AutoDiffCost) | %d | %.4f | %.3g |\n", pixels, tf, pixels / tf);
#ifdef LPUPPET_WITH_CERES
  {
    std::vector<std::unique_ptr<ceres::CostFunction>> costs;
    std::vector<const double*> params;
    for_each_residual(
        reg,
        [&](int l, const ColorFunctor& f) {
          costs.emplace_back(new ceres::AutoDiffCostFunction<ColorFunctor, 4, 3, 1>(new ColorFunctor(f)));
          params.push_back(pose.layers[l].data());
        },
        [](int, int, const JointFunctor&) {});
    double res[4], j0[12], j1[4];
    double* jac[2] = {j0, j1};
    const double tc = bench::median_seconds(quick ? 3 : 11, [&] {
      for (std::size_t i = 0; i < costs.size(); ++i) {
        const double* p[2] = {params[i], &scale};
        costs[i]->Evaluate(p, res, jac);
      }
    });
    std::printf("| Ceres AutoDiffCostFunction, the same functor (Evaluate only) | %d | %.4f | %.3g |\n", pixels, tc,
                pixels / tc);
  }
#endif
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && !std::strcmp(argv[1], "--quick");
  const int reps = quick ? 3 : 21;
#ifdef LPUPPET_WITH_CERES
  google::InitGoogleLogging(argv[0]);
  FLAGS_minloglevel = 3;  // Ceres warns on every rejected NaN step; we count them instead
#endif
  std::printf("## NIST StRD: lpuppet LM against Ceres %s (median of %d runs, one core)\n\n",
#ifdef LPUPPET_WITH_CERES
              CERES_VERSION_STRING,
#else
              "(not built: install libceres-dev)",
#endif
              reps);
  std::printf("| problem | start | digits (ours) | digits (Ceres) | iterations (ours) | iterations (Ceres) | final cost "
              "(ours) | final cost (Ceres) | relative cost difference | µs (ours) | µs (Ceres) | time ratio ours/Ceres |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  nist_row<test::Misra1a>("Misra1a", reps);
  nist_row<test::Thurber>("Thurber", reps);
  nist_row<test::MGH09>("MGH09", reps);
  nist_row<test::BoxBOD>("BoxBOD", reps);
  nist_row<test::Rat43>("Rat43", reps);
  nist_row<test::Eckerle4>("Eckerle4", reps);
  if (total_ceres > 0)
    std::printf("\nTotal: ours %.1f µs, Ceres %.1f µs, ratio %.2f\n", total_ours * 1e6, total_ceres * 1e6,
                total_ours / total_ceres);
  registration_rows(quick);
  return 0;
}
