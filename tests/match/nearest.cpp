#include <doctest/doctest.h>

#include <lpuppet/match/nearest.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <set>
#include <utility>
#include <vector>

using namespace lpuppet;

namespace {

/// Descriptor-like data: `clusters` centres spread over a low-dimensional
/// subspace (the structure real descriptors have) plus isotropic noise; the
/// targets are the references, shuffled, with a little more noise (so that
/// most have a true mutual nearest neighbour), plus some unrelated points.
struct Pairs {
  Eigen::MatrixXf ref, tgt;
};

Pairs clustered(int n, int dims, std::uint64_t seed, int clusters = 60, int subspace = 24, float noise = 3.f,
                float pair_noise = 2.f) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> N(0.f, 1.f);
  Eigen::MatrixXf basis(subspace, dims);
  for (Eigen::Index i = 0; i < basis.size(); ++i) basis.data()[i] = N(rng) / std::sqrt(float(subspace));
  Eigen::MatrixXf centres(clusters, dims);
  for (int c = 0; c < clusters; ++c) {
    Eigen::RowVectorXf z(subspace);
    for (int j = 0; j < subspace; ++j) z(j) = 4.f * N(rng);
    centres.row(c) = z * basis;
  }
  Pairs p;
  p.ref.resize(n, dims);
  for (int i = 0; i < n; ++i) {
    const int c = static_cast<int>(rng() % static_cast<std::uint64_t>(clusters));
    for (int j = 0; j < dims; ++j) p.ref(i, j) = centres(c, j) + noise * N(rng);
  }
  std::vector<int> perm(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) perm[static_cast<std::size_t>(i)] = i;
  std::shuffle(perm.begin(), perm.end(), rng);
  p.tgt.resize(n, dims);
  for (int i = 0; i < n; ++i) {
    const int s = perm[static_cast<std::size_t>(i)];
    if (i % 5 == 4) {  // an unrelated point
      const int c = static_cast<int>(rng() % static_cast<std::uint64_t>(clusters));
      for (int j = 0; j < dims; ++j) p.tgt(i, j) = centres(c, j) + noise * N(rng);
    } else {
      for (int j = 0; j < dims; ++j) p.tgt(i, j) = p.ref(s, j) + pair_noise * N(rng);
    }
  }
  return p;
}

/// Fraction of queries whose j-th distance matches brute force (relative 1e-4).
double recall(const Neighbors& a, const Neighbors& b, int j) {
  int ok = 0;
  for (Eigen::Index q = 0; q < a.distance.rows(); ++q)
    ok += std::abs(a.distance(q, j) - b.distance(q, j)) <= 1e-4f * std::max(1.f, b.distance(q, j));
  return double(ok) / double(a.distance.rows());
}

}  // namespace

TEST_CASE("nearest: the embedding's distances are lower bounds of the true ones") {
  const Pairs p = clustered(400, 298, 1);
  const Projection proj = fit_projection({&p.ref, &p.tgt}, 24);
  REQUIRE(proj.basis.rows() == 298);
  REQUIRE(proj.basis.cols() == 24);
  CHECK((proj.basis.transpose() * proj.basis - Eigen::MatrixXf::Identity(24, 24)).cwiseAbs().maxCoeff() < 1e-4f);
  const RowMatrixXf a = proj.embed(p.ref), b = proj.embed(p.tgt);
  REQUIRE(a.cols() == 25);
  int violations = 0;
  double ratio = 0;
  for (int i = 0; i < 200; ++i)
    for (int j = 0; j < 200; ++j) {
      const double lb = (a.row(i) - b.row(j)).norm(), d = (p.ref.row(i) - p.tgt.row(j)).norm();
      violations += lb > d * (1 + 1e-5) + 1e-4;
      ratio += lb / d;
    }
  CHECK(violations == 0);
  MESSAGE("mean ratio of the embedded to the true distance: " << ratio / 40000);
  // The principal directions capture most of the clustered structure.
  CHECK(ratio / 40000 > 0.5);
}

TEST_CASE("nearest: brute force against a plain loop") {
  const Pairs p = clustered(300, 40, 2);
  const Neighbors bf = knn_brute_force(p.tgt, p.ref, 4);
  for (Eigen::Index q = 0; q < p.ref.rows(); q += 7) {
    std::vector<std::pair<double, int>> all;
    for (Eigen::Index t = 0; t < p.tgt.rows(); ++t)
      all.emplace_back((p.ref.row(q) - p.tgt.row(t)).squaredNorm(), static_cast<int>(t));
    std::sort(all.begin(), all.end());
    for (int j = 0; j < 4; ++j)
      CHECK(bf.distance(q, j) == doctest::Approx(all[static_cast<std::size_t>(j)].first).epsilon(1e-4));
  }
  const NearestSets s = nearest_sets_brute_force(p.ref, p.tgt, 4);
  CHECK((s.forward.distance - bf.distance).cwiseAbs().maxCoeff() <= 1e-3f);
  // Mutual pairs by definition.
  const Neighbors back = knn_brute_force(p.ref, p.tgt, 1);
  std::set<std::pair<int, int>> mutual;
  for (Eigen::Index q = 0; q < p.ref.rows(); ++q)
    if (back.index(bf.index(q, 0), 0) == q) mutual.emplace(static_cast<int>(q), bf.index(q, 0));
  CHECK(std::set<std::pair<int, int>>(s.mutual.begin(), s.mutual.end()) == mutual);
}

TEST_CASE("nearest: the exact KD-tree search equals brute force (distances)") {
  const Pairs p = clustered(800, 298, 3);
  NearestOptions o;
  o.exact = true;
  const Neighbors kd = knn_search(p.tgt, p.ref, 5, o);
  const Neighbors bf = knn_brute_force(p.tgt, p.ref, 5);
  for (int j = 0; j < 5; ++j) CHECK(recall(kd, bf, j) == 1.0);
  const NearestSets s = nearest_sets(p.ref, p.tgt, 5, o), b = nearest_sets_brute_force(p.ref, p.tgt, 5);
  CHECK(s.mutual.size() == b.mutual.size());
  std::set<std::pair<int, int>> bs(b.mutual.begin(), b.mutual.end());
  int common = 0;
  for (const auto& m : s.mutual) common += bs.count(m) > 0 ? 1 : 0;
  CHECK(common == static_cast<int>(b.mutual.size()));  // (no exact ties in random data)
}

TEST_CASE("nearest: recall of the near-exact default against brute force") {
  const Pairs p = clustered(2000, 298, 4);
  const NearestOptions o;
  NearestStatistics st;
  const NearestSets s = nearest_sets(p.ref, p.tgt, 5, o, &st), b = nearest_sets_brute_force(p.ref, p.tgt, 5);
  const double r1 = recall(s.forward, b.forward, 0), r5 = recall(s.forward, b.forward, 4);
  std::set<std::pair<int, int>> bs(b.mutual.begin(), b.mutual.end());
  int common = 0;
  for (const auto& m : s.mutual) common += bs.count(m) > 0 ? 1 : 0;
  const double mutual_recall = double(common) / double(b.mutual.size());
  const double mutual_precision = s.mutual.empty() ? 1.0 : double(common) / double(s.mutual.size());
  MESSAGE("2000 x 2000 clustered descriptors (298 dims): nearest neighbour recall " << r1 << ", 5th neighbour " << r5
          << ", mutual nearest neighbours recall " << mutual_recall << " precision " << mutual_precision << " ("
          << b.mutual.size() << " true pairs); true distances computed per query: "
          << double(st.evaluations) / double(st.queries));
  CHECK(r1 >= 0.97);
  CHECK(r5 >= 0.5);
  CHECK(mutual_recall >= 0.99);
  CHECK(mutual_precision >= 0.99);
  CHECK(double(st.evaluations) / double(st.queries) < 0.1 * 2000);  // far from brute force
}

TEST_CASE("nearest: recall on hard data (independent draws, no true partners)") {
  // Every target is an unrelated point: nearest neighbours are decided by
  // the noise, the hardest case for a lower-bound embedding.
  Pairs p = clustered(2000, 298, 7, 40, 24, 3.f, 2.f);
  const Pairs q = clustered(2000, 298, 8, 40, 24, 3.f, 2.f);
  p.tgt = q.ref;
  NearestStatistics st;
  const NearestSets s = nearest_sets(p.ref, p.tgt, 5, NearestOptions{}, &st), b = nearest_sets_brute_force(p.ref, p.tgt, 5);
  const double r1 = recall(s.forward, b.forward, 0), r5 = recall(s.forward, b.forward, 4);
  std::set<std::pair<int, int>> bs(b.mutual.begin(), b.mutual.end());
  int common = 0;
  for (const auto& m : s.mutual) common += bs.count(m) > 0 ? 1 : 0;
  MESSAGE("hard data: nearest neighbour recall " << r1 << ", 5th neighbour " << r5 << ", mutual recall "
          << double(common) / double(b.mutual.size()) << " (" << b.mutual.size() << " true pairs); true distances per query "
          << double(st.evaluations) / double(st.queries));
  // Near-exact is measurably weaker here (the default trades this for speed
  // on descriptor-like data; NearestOptions::exact is the remedy).
  CHECK(r1 >= 0.4);
  CHECK(double(common) / double(b.mutual.size()) >= 0.4);
  // The exact mode is exact there too, at a price.
  NearestOptions exact;
  exact.exact = true;
  NearestStatistics se;
  const NearestSets e = nearest_sets(p.ref, p.tgt, 5, exact, &se);
  CHECK(recall(e.forward, b.forward, 0) == 1.0);
  CHECK(recall(e.forward, b.forward, 4) == 1.0);
  MESSAGE("hard data, exact mode: true distances per query " << double(se.evaluations) / double(se.queries));
}

TEST_CASE("nearest: any_closer is exact") {
  const Pairs p = clustered(500, 298, 5);
  const Projection proj = fit_projection({&p.ref, &p.tgt}, 16);
  const EmbeddedPoints data = embed_points(p.ref, proj), queries = embed_points(p.tgt, proj);
  const NearestIndex index(data);
  const Neighbors bf = knn_brute_force(p.ref, p.tgt, 2);
  int checked = 0;
  for (Eigen::Index t = 0; t < p.tgt.rows(); t += 3) {
    // Strictly closer than the nearest: no; than the second, excluding the nearest: no; than the second: yes.
    CHECK_FALSE(index.any_closer(queries, t, bf.distance(t, 0) * 0.9999f));
    CHECK_FALSE(index.any_closer(queries, t, bf.distance(t, 1) * 0.9999f, bf.index(t, 0)));
    CHECK(index.any_closer(queries, t, bf.distance(t, 1) * 1.0001f));
    ++checked;
  }
  CHECK(checked > 100);
}

TEST_CASE("nearest: edge cases") {
  const Pairs p = clustered(10, 8, 6, 3, 4);
  // More neighbours asked than points: padded with −1 and +∞.
  const Neighbors n = knn_search(p.tgt.topRows(3), p.ref, 5);
  CHECK(n.index.cols() == 5);
  for (Eigen::Index q = 0; q < n.index.rows(); ++q) {
    CHECK(n.index(q, 2) >= 0);
    CHECK(n.index(q, 3) == -1);
    CHECK(std::isinf(n.distance(q, 4)));
  }
  const Neighbors bn = knn_brute_force(p.tgt.topRows(3), p.ref, 5);
  CHECK(bn.index(0, 4) == -1);
  // Empty sets.
  const Eigen::MatrixXf none(0, 8);
  const NearestSets e = nearest_sets(none, p.tgt, 5);
  CHECK(e.forward.rows() == 0);
  CHECK(e.mutual.empty());
  const NearestSets f = nearest_sets(p.ref, none, 5);
  CHECK(f.forward.index.rows() == 10);
  CHECK(f.forward.index(0, 0) == -1);
  CHECK(f.mutual.empty());
  // Dimensions must agree.
  const Eigen::MatrixXf other(4, 9);
  CHECK_THROWS_AS(nearest_sets(p.ref, other, 5), Error);
  CHECK_THROWS_AS(knn_brute_force(p.ref, other, 2), Error);
}
