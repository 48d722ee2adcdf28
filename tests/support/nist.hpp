#pragma once
// The NIST StRD nonlinear regression problems (../shared/data/nist): parsing
// and the six models as Ceres-style residual functors.
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace lpuppet::test {

struct NistProblem {
  std::string name;
  std::vector<double> x, y;
  std::vector<double> start1, start2, certified;
  double certified_rss = 0;
  bool ok = false;
};

inline NistProblem read_nist(const std::string& path, const std::string& name) {
  NistProblem p;
  p.name = name;
  std::ifstream in(path);
  if (!in) return p;
  std::string line;
  bool data = false;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::string first;
    ls >> first;
    if (data) {
      double yv, xv;
      std::istringstream ds(line);
      if (ds >> yv >> xv) {
        p.y.push_back(yv);
        p.x.push_back(xv);
      }
      continue;
    }
    if (first.size() >= 2 && first[0] == 'b' && std::isdigit(static_cast<unsigned char>(first[1]))) {
      std::string eq;
      double s1, s2, c;
      if (ls >> eq >> s1 >> s2 >> c && eq == "=") {
        p.start1.push_back(s1);
        p.start2.push_back(s2);
        p.certified.push_back(c);
      }
    } else if (line.find("Residual Sum of Squares:") != std::string::npos) {
      p.certified_rss = std::stod(line.substr(line.find(':') + 1));
    } else if (first == "Data:" && line.find(" y ") != std::string::npos) {
      data = true;
    }
  }
  p.ok = !p.x.empty() && !p.certified.empty();
  return p;
}

// y = f(x; b): one residual y − f per observation. Templated as Ceres functors.
#define LPUPPET_NIST_MODEL(NAME, NB, EXPR)                       \
  struct NAME {                                                   \
    static constexpr int kParameters = NB;                        \
    double x, y;                                                  \
    template <class T>                                            \
    bool operator()(const T* b, T* r) const {                     \
      using std::exp;                                             \
      using std::pow;                                             \
      const T X(x);                                               \
      r[0] = T(y) - (EXPR);                                       \
      return true;                                                \
    }                                                             \
  };
LPUPPET_NIST_MODEL(Misra1a, 2, b[0] * (T(1) - exp(-b[1] * X)))
LPUPPET_NIST_MODEL(Thurber, 7,
                   (b[0] + b[1] * X + b[2] * X * X + b[3] * X * X * X) /
                       (T(1) + b[4] * X + b[5] * X * X + b[6] * X * X * X))
LPUPPET_NIST_MODEL(MGH09, 4, b[0] * (X * X + X * b[1]) / (X * X + X * b[2] + b[3]))
LPUPPET_NIST_MODEL(BoxBOD, 2, b[0] * (T(1) - exp(-b[1] * X)))
LPUPPET_NIST_MODEL(Rat43, 4, b[0] / pow(T(1) + exp(b[1] - b[2] * X), T(1) / b[3]))
LPUPPET_NIST_MODEL(Eckerle4, 3, (b[0] / b[1]) * exp(T(-0.5) * ((X - b[2]) / b[1]) * ((X - b[2]) / b[1])))
#undef LPUPPET_NIST_MODEL

/// Number of matching significant digits (log relative error), as Ceres' nist.cc.
inline double matching_digits(double got, double want) {
  const double rel = std::abs(got - want) / std::abs(want);
  return rel == 0 ? 16.0 : std::min(16.0, -std::log10(rel));
}

}  // namespace lpuppet::test
