// The closed loop an arnac_torch run deployed its controller in, without Python: the exported
// controller (arnac::Controller) on MuJoCo's C API.
//
//   arnac_closed_loop PACKAGE.pt2 ROBOT.xml [--T seconds] [--out trajectory.csv]
//                     [--fault KIND@SECONDS]...
//
// PACKAGE.pt2 and ROBOT.xml come from `python -m arnac_torch.export CKPT --out PACKAGE.pt2
// --mjcf ROBOT.xml`. The package's metadata `scenario` is the rest of the loop (friction,
// payload, disturbance, q(0), T, dt, torque limits); the plant follows the package's own
// modelling choices: MuJoCo's RK4 at dt, one step per control period, tau held; viscous +
// Coulomb sgn friction and the disturbance u applied as qfrc_applied at every RK4 stage (the
// control callback: stage times t, t+h/2, t+h/2, t+h); the payload a welded body whose mass is
// set at each period. Per period k (t_k = k dt): read (q, qd), tau = controller.update(q, qd,
// t_k) (timed), clip tau to the plant's limits (the actuators), step the plant. The error
// q_d - q is summed over the samples t = 0, dt, ..., T (the last one measured, not integrated),
// as eq. 31 in the package.
//
// The last line of stdout is one JSON object: rmse (per joint, rad), steps, latency_us
// {p50, p99, p999, max} of update(), allocations_per_step (heap allocations inside update(),
// counted by the malloc hook below after a warm-up), deadline_misses (updates longer than dt;
// the simulated plant waits for them, so a loaded machine changes the count, not the RMSE),
// status_counts {status: periods} and faults (one entry per --fault).
//
// Faults (the reading the controller gets at t, not the plant): nan_q, inf_qd, absurd_qd
// (|qd_1| = 1e3 rad/s), offset_q (q read 2 rad off: an over-limit command), weights (W x 1e6
// before the update), stall (update takes 5 ms longer: a deadline miss; the plant keeps the
// previous period's torque, as a driver holds its last command), wrong_size (update called with
// n + 1 entries: a std::invalid_argument, reported, the period then runs normally).
#include <mujoco/mujoco.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "arnac/controller.h"

// -- the malloc hook: every heap allocation of the process while `counting` is on ------------
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
}
namespace {
std::atomic<bool> counting{false};
std::atomic<long> allocations{0};
inline void count() {
  if (counting.load(std::memory_order_relaxed)) allocations.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace
extern "C" {
void* malloc(std::size_t size) { count(); return __libc_malloc(size); }
void* calloc(std::size_t n, std::size_t size) { count(); return __libc_calloc(n, size); }
void* realloc(void* p, std::size_t size) { count(); return __libc_realloc(p, size); }
void* memalign(std::size_t a, std::size_t size) { count(); return __libc_memalign(a, size); }
void* aligned_alloc(std::size_t a, std::size_t size) { count(); return __libc_memalign(a, size); }
int posix_memalign(void** out, std::size_t a, std::size_t size) {
  count();
  *out = __libc_memalign(a, size);
  return *out == nullptr ? 12 /* ENOMEM */ : 0;
}
}

namespace {

// -- the few JSON shapes of the package's scenario metadata --------------------------------
std::string json_field(const std::string& text, const std::string& key) {
  const auto at = text.find("\"" + key + "\":");
  if (at == std::string::npos) throw std::runtime_error("scenario metadata lacks " + key);
  auto begin = text.find_first_not_of(' ', at + key.size() + 3);
  auto end = text[begin] == '[' ? text.find(']', begin) + 1 : text.find_first_of(",}", begin);
  return text.substr(begin, end - begin);
}
bool json_null(const std::string& text, const std::string& key) {
  return json_field(text, key) == "null";
}
double json_number(const std::string& text, const std::string& key) {
  return std::stod(json_field(text, key));
}
std::vector<double> json_numbers(const std::string& text, const std::string& key) {
  std::string field = json_field(text, key);
  std::vector<double> out;
  if (field == "null") return out;
  std::replace(field.begin(), field.end(), ',', ' ');
  std::istringstream in(field.substr(1, field.size() - 2));
  std::string item;
  while (in >> item) out.push_back(item == "null" ? INFINITY : std::stod(item));
  return out;
}

// -- the plant: what MuJoCo's control callback reads at each RK4 stage ----------------------
struct Plant {
  int n = 0;
  double dt = 0.0;
  bool friction = false;
  std::vector<double> viscous, coulomb, tau, u;  // u: 3 rows (t, t + dt/2, t + dt) of n
};
Plant plant;

void control(const mjModel*, mjData* d) {
  // d->time is reset to 0 at each step: stage times 0, h/2, h/2, h -> u rows 0, 1, 1, 2
  const double t = d->time;
  const int row = t < 0.25 * plant.dt ? 0 : t < 0.75 * plant.dt ? 1 : 2;
  for (int j = 0; j < plant.n; ++j) {
    double force = plant.tau[j] - plant.u[row * plant.n + j];
    if (plant.friction) {
      const double v = d->qvel[j];
      force = force - (plant.viscous[j] * v + plant.coulomb[j] * ((v > 0) - (v < 0)));
    }
    d->qfrc_applied[j] = force;
  }
}

struct Fault {
  std::string kind;
  double time = 0.0;
  long step = -1;
  int status = -1;
  bool finite = true, within = true;
  std::string message;
};

int usage() {
  std::cerr << "usage: arnac_closed_loop PACKAGE.pt2 ROBOT.xml [--T seconds] "
               "[--out trajectory.csv] [--fault KIND@SECONDS]...\n";
  return 2;
}

double percentile(const std::vector<double>& sorted, double p) {
  const auto i = static_cast<std::size_t>(std::ceil(p * static_cast<double>(sorted.size()))) - 1;
  return sorted[std::min(sorted.size() - 1, i)];
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) return usage();
  const std::string package = argv[1], xml = argv[2];
  double horizon = -1.0;
  std::string csv;
  std::vector<Fault> faults;
  const std::vector<std::string> kinds = {"nan_q",   "inf_qd", "absurd_qd",  "offset_q",
                                          "weights", "stall",  "wrong_size"};
  for (int i = 3; i < argc; ++i) {
    const std::string arg = argv[i];
    if (i + 1 >= argc) return usage();
    const std::string value = argv[++i];
    if (arg == "--T") {
      horizon = std::stod(value);
    } else if (arg == "--out") {
      csv = value;
    } else if (arg == "--fault") {
      const auto at = value.find('@');
      Fault fault{value.substr(0, at)};
      if (at == std::string::npos ||
          std::find(kinds.begin(), kinds.end(), fault.kind) == kinds.end()) {
        std::cerr << "error: --fault " << value << ": expected KIND@SECONDS with KIND one of "
                     "nan_q, inf_qd, absurd_qd, offset_q, weights, stall, wrong_size\n";
        return 2;
      }
      fault.time = std::stod(value.substr(at + 1));
      faults.push_back(fault);
    } else {
      return usage();
    }
  }
  for (const auto& path : {package, xml}) {
    if (!std::filesystem::is_regular_file(path)) {
      std::cerr << "error: " << path << ": not found\n";
      return 2;
    }
  }
  torch::NoGradGuard no_grad;
  torch::set_num_threads(1);  // a 1 kHz loop owns one core; tiny kernels gain nothing from more
  std::unique_ptr<arnac::Controller> controller;
  try {
    controller = std::make_unique<arnac::Controller>(package);
  } catch (const std::exception& exc) {
    std::cerr << "error: " << package << ": " << exc.what() << "\n";
    return 2;
  }
  const int n = controller->dof();
  const std::string scenario = controller->metadata().at("scenario");
  char error[1000] = "";
  mjModel* model = mj_loadXML(xml.c_str(), nullptr, error, sizeof(error));
  if (model == nullptr) {
    std::cerr << "error: " << xml << ": " << error << "\n";
    return 2;
  }
  if (model->nv != n) {
    std::cerr << "error: " << xml << " has " << model->nv << " joints but the package's "
              << "controller " << n << "\n";
    return 2;
  }
  const int payload_body = mj_name2id(model, mjOBJ_BODY, "arnac_payload");
  if (payload_body < 0) {
    std::cerr << "error: " << xml << ": no body arnac_payload (write it with export --mjcf)\n";
    return 2;
  }
  model->body_inertia[3 * payload_body] = model->body_inertia[3 * payload_body + 1] =
      model->body_inertia[3 * payload_body + 2] = 0.0;  // a point mass (eq. 29)
  mjData* data = mj_makeData(model);

  const double dt = json_number(scenario, "dt");
  model->opt.timestep = dt;
  const double T = horizon > 0 ? horizon : json_number(scenario, "T");
  const long steps = std::lround(T / dt);
  const auto q0 = json_numbers(scenario, "q0"), qd0 = json_numbers(scenario, "qd0");
  const auto amplitude = json_numbers(scenario, "disturbance_amplitude");
  const double frequency = json_number(scenario, "disturbance_frequency");
  const double tolerance = json_number(scenario, "event_tolerance");
  const bool disturbed = !json_null(scenario, "disturbance_time");
  const double disturbance_time = disturbed ? json_number(scenario, "disturbance_time") : 0.0;
  const bool loaded = !json_null(scenario, "payload_time");
  const double payload_time = loaded ? json_number(scenario, "payload_time") : 0.0;
  const double payload_mass = json_number(scenario, "payload_mass");
  auto limit = json_numbers(scenario, "torque_limit");
  if (limit.empty()) limit.assign(n, INFINITY);
  plant.n = n;
  plant.dt = dt;
  plant.friction = json_field(scenario, "friction") == "true";
  plant.viscous = json_numbers(scenario, "viscous");
  plant.coulomb = json_numbers(scenario, "coulomb");
  plant.tau.assign(n, 0.0);
  plant.u.assign(3 * n, 0.0);
  mjcb_control = control;
  for (auto& fault : faults) fault.step = std::lround(fault.time / dt);

  std::copy(q0.begin(), q0.end(), data->qpos);
  std::copy(qd0.begin(), qd0.end(), data->qvel);
  std::vector<double> q(q0), qd(qd0), reading(n), reading_d(n), squared(n, 0.0);
  controller->reset(q);
  std::vector<double> micros;
  micros.reserve(static_cast<std::size_t>(steps + 1));
  std::map<int, long> status_counts;
  long misses = 0;
  const long warmup = std::min<long>(100, steps / 10);
  long counted_steps = 0;
  std::FILE* out = csv.empty() ? nullptr : std::fopen(csv.c_str(), "w");
  if (!csv.empty() && out == nullptr) {
    std::cerr << "error: cannot write " << csv << "\n";
    return 2;
  }
  if (out != nullptr) {
    std::fprintf(out, "t");
    for (const char* name : {"q", "qd", "tau"})
      for (int j = 0; j < n; ++j) std::fprintf(out, ",%s%d", name, j + 1);
    std::fprintf(out, ",status\n");
  }
  std::vector<double> previous(n, 0.0), applied(n, 0.0);
  for (long k = 0; k <= steps; ++k) {
    const double t = static_cast<double>(k) * dt;
    reading = q;
    reading_d = qd;
    Fault* fault = nullptr;
    for (auto& f : faults)
      if (f.step == k) fault = &f;
    bool stall = false;
    if (fault != nullptr) {
      const auto& kind = fault->kind;
      if (kind == "nan_q") reading[0] = NAN;
      if (kind == "inf_qd") reading_d[n - 1] = INFINITY;
      if (kind == "absurd_qd") reading_d[0] = 1e3;
      if (kind == "offset_q")
        for (auto& v : reading) v -= 2.0;
      if (kind == "weights") controller->state().mul_(1e6);
      if (kind == "stall") stall = true;
      if (kind == "wrong_size") {
        std::vector<double> longer(reading);
        longer.push_back(0.0);
        try {
          controller->update(longer, reading_d, t);
          fault->message = "no error";
        } catch (const std::invalid_argument& exc) {
          fault->message = exc.what();
        }
      }
    }
    const bool measured = k >= warmup && k < steps;
    if (measured) counting = true;
    const auto start = std::chrono::steady_clock::now();
    const auto tau = controller->update(reading, reading_d, t);
    if (stall) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    const auto stop = std::chrono::steady_clock::now();
    counting = false;
    if (measured) ++counted_steps;
    const double us = std::chrono::duration<double, std::micro>(stop - start).count();
    micros.push_back(us);
    const bool late = us > dt * 1e6;
    misses += late;
    const int status = controller->status();
    ++status_counts[status];
    for (int j = 0; j < n; ++j) {
      // the stalled step's torque misses its period (a driver holds the last command); other
      // late steps are only counted: the simulated plant waits for them
      const double held = stall ? previous[j] : tau[j];
      applied[j] = std::clamp(held, -limit[j], limit[j]);  // the actuators' saturation
    }
    if (fault != nullptr) {
      fault->status = status;
      for (int j = 0; j < n; ++j) {
        fault->finite = fault->finite && std::isfinite(tau[j]);
        fault->within = fault->within && std::abs(tau[j]) <= limit[j];
      }
    }
    const auto ref = controller->reference();
    for (int j = 0; j < n; ++j) {
      const double e = ref[j] - q[j];
      squared[j] = squared[j] + e * e;
    }
    if (out != nullptr) {
      std::fprintf(out, "%.17g", t);
      for (const auto* v : {&q, &qd, &applied})
        for (int j = 0; j < n; ++j) std::fprintf(out, ",%.17g", (*v)[j]);
      std::fprintf(out, ",%d\n", status);
    }
    if (k == steps) break;  // the last sample is measured, not integrated
    previous = applied;
    // the period's inputs: u at the RK4 stage times, the payload, tau held
    const bool disturbance_on = disturbed && t >= disturbance_time - tolerance;
    for (int row = 0; row < 3; ++row) {
      const double stage = t + (0.5 * row) * dt;
      for (int j = 0; j < n; ++j) {
        const double wt = frequency * stage;
        const double wave = j % 2 == 0 ? std::cos(wt) : std::sin(wt);
        plant.u[row * n + j] = disturbance_on ? amplitude[j] * wave : 0.0;
      }
    }
    model->body_mass[payload_body] = loaded && t >= payload_time - tolerance ? payload_mass : 0.0;
    plant.tau = applied;
    data->time = 0.0;
    std::copy(q.begin(), q.end(), data->qpos);
    std::copy(qd.begin(), qd.end(), data->qvel);
    mj_step(model, data);
    std::copy(data->qpos, data->qpos + n, q.begin());
    std::copy(data->qvel, data->qvel + n, qd.begin());
  }
  if (out != nullptr) std::fclose(out);

  std::vector<double> sorted(micros);
  std::sort(sorted.begin(), sorted.end());
  std::printf("{\"rmse\": [");
  for (int j = 0; j < n; ++j)
    std::printf("%s%.17g", j ? ", " : "", std::sqrt(squared[j] / static_cast<double>(steps + 1)));
  std::printf("], \"steps\": %ld, \"dt\": %.17g, \"latency_us\": {\"p50\": %.3f, \"p99\": %.3f, "
              "\"p999\": %.3f, \"max\": %.3f}, \"allocations_per_step\": %.3f, "
              "\"deadline_misses\": %ld, \"status_counts\": {",
              steps, dt, percentile(sorted, 0.5), percentile(sorted, 0.99),
              percentile(sorted, 0.999), sorted.back(),
              counted_steps ? static_cast<double>(allocations.load()) / counted_steps : 0.0,
              misses);
  bool first = true;
  for (const auto& [status, count] : status_counts) {
    std::printf("%s\"%d\": %ld", first ? "" : ", ", status, count);
    first = false;
  }
  std::printf("}, \"faults\": [");
  for (std::size_t i = 0; i < faults.size(); ++i) {
    const auto& f = faults[i];
    std::string message = f.message;
    std::replace(message.begin(), message.end(), '"', '\'');
    std::printf("%s{\"kind\": \"%s\", \"t\": %.17g, \"status\": %d, \"finite\": %s, "
                "\"within_limits\": %s, \"message\": \"%s\"}",
                i ? ", " : "", f.kind.c_str(), f.time, f.status, f.finite ? "true" : "false",
                f.within ? "true" : "false", message.c_str());
  }
  std::printf("]}\n");
  mj_deleteData(data);
  mj_deleteModel(model);
  return 0;
}
