// A 1 kHz control loop's view of an exported arnac_torch controller (python -m arnac_torch.export).
//
//   arnac_step PACKAGE.pt2 INPUT.txt OUTPUT.txt
//
// INPUT.txt: a first line "S B n" (samples, robots, joints), then S lines of 5*B*n numbers:
// q, qd, q_d, qd_d, qdd_d, each [B, n] row-major. `python -m arnac_torch.export CKPT --out
// PACKAGE.pt2 --states INPUT.txt` writes the run's own closed loop in this form (then OUTPUT.txt
// is the run's torques). The program runs the package's "init" model
// on the first q (W0, the controller state at reset), then its "step" model once per line,
// carrying W from step to step, and writes S lines of B*n torques (%.17g: exact for float64).
// It prints the step latency (median and p99 over the samples) on stderr.
#include <torch/csrc/inductor/aoti_package/model_package_loader.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

int main(int argc, char** argv) {
  if (argc != 4) {
    std::cerr << "usage: arnac_step PACKAGE.pt2 INPUT.txt OUTPUT.txt\n";
    return 2;
  }
  for (const char* path : {argv[1], argv[2]}) {
    if (!std::filesystem::is_regular_file(path)) {
      std::cerr << "error: " << path << ": not found\n";
      return 2;
    }
  }
  torch::NoGradGuard no_grad;
  torch::set_num_threads(1);  // a 1 kHz loop owns one core; tiny kernels gain nothing from more
  torch::inductor::AOTIModelPackageLoader init(argv[1], "init");
  torch::inductor::AOTIModelPackageLoader step(argv[1], "step");
  const auto metadata = step.get_metadata();
  const auto dtype_entry = metadata.find("arnac_torch.dtype");
  const bool single = dtype_entry != metadata.end() && dtype_entry->second == "float32";
  const auto dtype = single ? torch::kFloat32 : torch::kFloat64;

  std::ifstream in(argv[2]);
  long samples = 0, batch = 0, dof = 0;
  if (!(in >> samples >> batch >> dof) || samples < 1 || batch < 1 || dof < 1) {
    std::cerr << "error: " << argv[2] << ": the first line must be 'S B n'\n";
    return 2;
  }
  std::vector<double> values(static_cast<size_t>(samples * 5 * batch * dof));
  for (auto& v : values) {
    if (!(in >> v)) {
      std::cerr << "error: " << argv[2] << ": expected " << values.size() << " numbers\n";
      return 2;
    }
  }
  // Preallocated inputs: a copy into existing tensors per step, no allocation in the loop.
  const auto options = torch::TensorOptions().dtype(torch::kFloat64);
  std::vector<at::Tensor> inputs;
  for (int i = 0; i < 5; ++i) inputs.push_back(torch::empty({batch, dof}, options.dtype(dtype)));
  const long block = batch * dof;
  auto load = [&](long k) {
    for (int i = 0; i < 5; ++i) {
      auto source = torch::from_blob(values.data() + (k * 5 + i) * block, {batch, dof}, options);
      inputs[i].copy_(source);
    }
  };
  load(0);
  at::Tensor weights = init.run({inputs[0]})[0];

  std::vector<double> torques(static_cast<size_t>(samples * block));
  std::vector<double> micros(static_cast<size_t>(samples));
  for (long k = 0; k < samples; ++k) {
    load(k);
    const auto start = std::chrono::steady_clock::now();
    auto out = step.run({inputs[0], inputs[1], inputs[2], inputs[3], inputs[4], weights});
    const auto stop = std::chrono::steady_clock::now();
    micros[k] = std::chrono::duration<double, std::micro>(stop - start).count();
    weights = out[1];
    auto tau = out[0].to(torch::kFloat64).contiguous();
    std::copy(tau.data_ptr<double>(), tau.data_ptr<double>() + block, torques.data() + k * block);
  }

  std::FILE* file = std::fopen(argv[3], "w");
  if (file == nullptr) {
    std::cerr << "error: cannot write " << argv[3] << "\n";
    return 2;
  }
  for (long k = 0; k < samples; ++k) {
    for (long j = 0; j < block; ++j) {
      std::fprintf(file, j ? " %.17g" : "%.17g", torques[k * block + j]);
    }
    std::fprintf(file, "\n");
  }
  std::fclose(file);
  std::sort(micros.begin(), micros.end());
  const double median = micros[micros.size() / 2];
  const double p99 = micros[std::min(micros.size() - 1, micros.size() * 99 / 100)];
  std::fprintf(stderr, "%ld steps: median %.2f us, p99 %.2f us per step\n", samples, median, p99);
  return 0;
}
