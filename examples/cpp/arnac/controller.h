// arnac::Controller: an exported arnac_torch controller (python -m arnac_torch.export) as the
// small object a robot stack calls once per control period. No Python.
//
//   arnac::Controller controller("arnac.pt2");        // load: the models init, step, reference
//   controller.reset(q0);                             // W = init(q0), the state at reset
//   auto tau = controller.update(q, qd, t);           // one period at time t: tau [n]
//   if (controller.status() & arnac::kFallback) ...   // which safety rule acted (bit flags)
//
// update() reads the desired trajectory at t from the package's `reference` model, runs its
// `step` model (the law inside the safety layer) on preallocated input tensors and keeps the
// state W for the next call. Sizes are checked at this boundary: a q or qd of the wrong length
// throws std::invalid_argument (the compiled model itself does not check, and would read past
// its buffers). One robot (the package's batch must be 1); float64 or float32 packages.
#pragma once

#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace arnac {

// The bits of status(): 0 means the law ran untouched.
constexpr std::int32_t kClipped = 1;      // tau clipped to the torque limits
constexpr std::int32_t kFallback = 2;     // bad input (NaN/inf, |qd| beyond its bound): fallback law
constexpr std::int32_t kWeightBound = 4;  // ||W|| projected back onto its bound
constexpr std::int32_t kReflex = 8;       // a joint beyond its URDF range: reflex torque added

class Controller {
 public:
  // Loads the package; throws std::runtime_error if it has no `reference` model or batch != 1.
  explicit Controller(const std::string& package);

  int dof() const { return dof_; }
  double dt() const { return dt_; }
  // The package's metadata, keys without the "arnac_torch." prefix, values as JSON text.
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  // The controller state at reset, from the robot's position q [n].
  void reset(std::span<const double> q);
  // One control period: the torque for the reading (q, qd) [n] at time t (s).
  std::span<const double> update(std::span<const double> q, std::span<const double> qd, double t);
  // The status bits of the last update().
  std::int32_t status() const { return status_; }
  // The desired (q_d, qd_d, qdd_d) of the last update(), [3 * n].
  std::span<const double> reference() const { return reference_values_; }
  // The adaptive state W [1, r, n] (r = 0 for a memory-less law); writable for fault tests.
  at::Tensor& state() { return weights_; }

 private:
  void check(const char* name, std::span<const double> values) const;
  void write(at::Tensor& tensor, std::span<const double> values);
  void read(const at::Tensor& tensor, std::vector<double>& out, std::size_t offset);

  std::unique_ptr<torch::inductor::AOTIModelPackageLoader> init_, step_, reference_;
  std::map<std::string, std::string> metadata_;
  int dof_ = 0;
  double dt_ = 0.0;
  bool single_ = false;
  at::Tensor q_, qd_, time_, weights_;
  std::vector<at::Tensor> step_inputs_, reference_inputs_;
  std::vector<double> tau_, reference_values_;
  std::int32_t status_ = 0;
};

}  // namespace arnac
