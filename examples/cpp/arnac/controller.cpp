#include "controller.h"

#include <algorithm>
#include <stdexcept>

namespace arnac {
namespace {

constexpr const char* kPrefix = "arnac_torch.";

int metadata_int(const std::map<std::string, std::string>& metadata, const std::string& key) {
  const auto found = metadata.find(key);
  if (found == metadata.end()) throw std::runtime_error("package metadata lacks " + key);
  return std::stoi(found->second);
}

}  // namespace

Controller::Controller(const std::string& package) {
  init_ = std::make_unique<torch::inductor::AOTIModelPackageLoader>(package, "init");
  step_ = std::make_unique<torch::inductor::AOTIModelPackageLoader>(package, "step");
  for (const auto& [key, value] : step_->get_metadata()) {
    if (key.rfind(kPrefix, 0) == 0) metadata_[key.substr(std::string(kPrefix).size())] = value;
  }
  if (metadata_.count("scenario") == 0 || metadata_["scenario"] == "null") {
    throw std::runtime_error(package + ": no reference model (its checkpoint records no run)");
  }
  reference_ = std::make_unique<torch::inductor::AOTIModelPackageLoader>(package, "reference");
  if (metadata_int(metadata_, "batch") != 1) {
    throw std::runtime_error(package + ": arnac::Controller drives one robot (export --batch 1)");
  }
  dof_ = metadata_int(metadata_, "dof");
  dt_ = std::stod(metadata_.at("dt"));
  single_ = metadata_.at("dtype") == "float32";
  const auto options = torch::TensorOptions().dtype(single_ ? torch::kFloat32 : torch::kFloat64);
  q_ = torch::zeros({1, dof_}, options);
  qd_ = torch::zeros({1, dof_}, options);
  time_ = torch::zeros({1}, torch::TensorOptions().dtype(torch::kFloat64));
  weights_ = torch::zeros({1, metadata_int(metadata_, "state_rows"), dof_}, options);
  step_inputs_ = {q_, qd_, q_, q_, q_, weights_};
  reference_inputs_ = {time_};
  tau_.assign(dof_, 0.0);
  reference_values_.assign(3 * dof_, 0.0);
}

void Controller::check(const char* name, std::span<const double> values) const {
  if (values.size() != static_cast<std::size_t>(dof_)) {
    throw std::invalid_argument(std::string("arnac::Controller: ") + name + " has " +
                                std::to_string(values.size()) + " entries, the package's robot " +
                                std::to_string(dof_) + " joints");
  }
}

void Controller::write(at::Tensor& tensor, std::span<const double> values) {
  if (single_) {
    std::transform(values.begin(), values.end(), tensor.data_ptr<float>(),
                   [](double v) { return static_cast<float>(v); });
  } else {
    std::copy(values.begin(), values.end(), tensor.data_ptr<double>());
  }
}

void Controller::read(const at::Tensor& tensor, std::vector<double>& out, std::size_t offset) {
  if (single_) {
    const float* data = tensor.data_ptr<float>();
    for (int j = 0; j < dof_; ++j) out[offset + j] = data[j];
  } else {
    const double* data = tensor.data_ptr<double>();
    std::copy(data, data + dof_, out.begin() + static_cast<long>(offset));
  }
}

void Controller::reset(std::span<const double> q) {
  check("q", q);
  write(q_, q);
  weights_ = init_->run({q_})[0];
  status_ = 0;
}

std::span<const double> Controller::update(std::span<const double> q, std::span<const double> qd,
                                           double t) {
  check("q", q);
  check("qd", qd);
  write(q_, q);
  write(qd_, qd);
  time_.data_ptr<double>()[0] = t;
  auto reference = reference_->run(reference_inputs_);
  for (int i = 0; i < 3; ++i) {
    read(reference[i], reference_values_, static_cast<std::size_t>(i * dof_));
    step_inputs_[2 + i] = reference[i];
  }
  step_inputs_[5] = weights_;
  auto out = step_->run(step_inputs_);
  read(out[0], tau_, 0);
  weights_ = out[1];
  status_ = out[2].data_ptr<std::int32_t>()[0];
  return tau_;
}

}  // namespace arnac
