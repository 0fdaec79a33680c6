// XLA FFI handlers that step the MP-MuJoCo envs in MuJoCo C (backend="mujoco", envs/mujoco_native.py).
//
// The same work as NativeStepper.reset_host / step_host, without Python: no GIL and none of
// jax.pure_callback's per-call cost, which at N = 256 was as large as the policy's. Each call
// loads the rows it is handed into a batch (mjBatch, MuJoCo's batched simulation), steps it and
// writes the new rows and the fields an env reads into XLA's result buffers, so the physics
// state lives only in those arrays (the batch is scratch space, reused across calls).
//
// Built on first use by envs/native_build.py against the installed jaxlib's FFI headers and the
// installed mujoco's headers and library.

#include <cmath>
#include <cstdio>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include <mujoco/mjbatch.h>
#include <mujoco/mujoco.h>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kSpec = mjSTATE_INTEGRATION;

struct Batch {
  mjBatch* b = nullptr;
  std::vector<const mjtNum*> outputs;  // per field: its (nsim x size) copy-out storage, or null
};

// One env's model, step size and returned fields, registered from Python.
struct Stepper {
  mjModel* model = nullptr;
  int frame_skip = 1;
  int nstate = 0;
  std::vector<std::string> fields;  // in result order (after the state rows)
  std::vector<int> sizes;           // floats per member of each field
  std::mutex mu;
  std::map<std::pair<int64_t, int64_t>, std::vector<Batch>> free;  // (nsim, nthread) -> idle batches

  ~Stepper() {
    for (auto& kv : free)
      for (auto& batch : kv.second) mjb_deleteBatch(batch.b);
    mj_deleteModel(model);
  }
};

std::mutex g_mu;
// id -> (stepper, registrations). Ids are content keys (Python derives them from the model's
// bytes, frame skip and fields), so steppers of equal content share one entry, counted.
std::map<int64_t, std::pair<std::shared_ptr<Stepper>, int64_t>> g_steppers;

std::shared_ptr<Stepper> Find(int64_t id) {
  std::lock_guard<std::mutex> lock(g_mu);
  auto it = g_steppers.find(id);
  return it == g_steppers.end() ? nullptr : it->second.first;
}

// Components of the state row (offset into a row, size).
std::pair<int, int> Component(const mjModel* m, int bit) {
  int start = mj_stateSize(m, kSpec & (bit - 1));
  return {start, mj_stateSize(m, bit)};
}

// A batch taken from the pool for one call and put back after it: concurrent calls (one per
// device of a split rollout) each get their own.
class Lease {
 public:
  Lease(Stepper* s, int64_t nsim, int64_t nthread) : s_(s), key_(nsim, nthread) {
    {
      std::lock_guard<std::mutex> lock(s_->mu);
      auto& idle = s_->free[key_];
      if (!idle.empty()) {
        batch_ = idle.back();
        idle.pop_back();
        return;
      }
    }
    mjBatchConfig config;
    mjb_defaultConfig(&config);
    config.nthread = static_cast<int>(nthread);
    char error[256] = "";
    batch_.b = mjb_makeBatch(s_->model, static_cast<int>(nsim), &config, error, sizeof(error));
    if (!batch_.b) {
      error_ = error;
      return;
    }
    for (const std::string& f : s_->fields) {
      const mjtNum* out = nullptr;
      if (f != "qpos" && f != "qvel") {
        int size = 0, elemsize = 0;
        out = static_cast<const mjtNum*>(mjb_output(batch_.b, f.c_str(), &size, &elemsize));
        if (!out || elemsize != static_cast<int>(sizeof(mjtNum))) error_ = "mjb_output failed for " + f;
      }
      batch_.outputs.push_back(out);
    }
  }
  ~Lease() {
    if (!batch_.b) return;
    if (!error_.empty()) {  // a half-made batch must not be handed to a later call
      mjb_deleteBatch(batch_.b);
      return;
    }
    std::lock_guard<std::mutex> lock(s_->mu);
    s_->free[key_].push_back(batch_);
  }
  const std::string& error() const { return error_; }
  const Batch& batch() const { return batch_; }

 private:
  Stepper* s_;
  std::pair<int64_t, int64_t> key_;
  Batch batch_;
  std::string error_;
};

// The new rows and the fields of every member; a member whose call failed (MuJoCo raised) keeps
// its rows and gets NaN fields, so it is never selected.
ffi::Error WriteResults(Stepper* s, const Batch& batch, int64_t n, ffi::RemainingRets rets) {
  const mjModel* m = s->model;
  const mjtNum* state = mjb_state(batch.b);
  const int* status = mjb_status(batch.b);
  auto raw = rets.get<ffi::AnyBuffer>(0);
  if (!raw.has_value()) return raw.error();
  if ((*raw)->size_bytes() != static_cast<size_t>(n) * s->nstate * sizeof(mjtNum))
    return ffi::Error::InvalidArgument("state result has the wrong size");
  std::memcpy((*raw)->untyped_data(), state, (*raw)->size_bytes());
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (size_t k = 0; k < s->fields.size(); ++k) {
    auto out = rets.get<ffi::Buffer<ffi::F32>>(k + 1);
    if (!out.has_value()) return out.error();
    const int size = s->sizes[k];
    if ((*out)->element_count() != static_cast<size_t>(n) * size)
      return ffi::Error::InvalidArgument("result for " + s->fields[k] + " has the wrong size");
    float* dst = (*out)->typed_data();
    const mjtNum* src = batch.outputs[k];
    int offset = 0, stride = size;
    if (!src) {  // qpos or qvel: read from the state rows
      offset = Component(m, s->fields[k] == "qpos" ? mjSTATE_QPOS : mjSTATE_QVEL).first;
      src = state;
      stride = s->nstate;
    }
    for (int64_t i = 0; i < n; ++i) {
      const mjtNum* row = src + i * stride + offset;
      for (int j = 0; j < size; ++j) dst[i * size + j] = status[i] ? nan : static_cast<float>(row[j]);
    }
  }
  return ffi::Error::Success();
}

ffi::Error StepImpl(ffi::AnyBuffer raw, ffi::Buffer<ffi::F32> ctrl, ffi::RemainingRets rets, int64_t stepper,
                    int64_t nthread) {
  std::shared_ptr<Stepper> s = Find(stepper);
  if (!s) return ffi::Error::InvalidArgument("native stepper is not registered in this process");
  const mjModel* m = s->model;
  const size_t row_bytes = s->nstate * sizeof(mjtNum);
  if (raw.size_bytes() % row_bytes) return ffi::Error::InvalidArgument("state rows have the wrong size");
  const int64_t n = raw.size_bytes() / row_bytes;
  if (ctrl.element_count() != static_cast<size_t>(n) * m->nu)
    return ffi::Error::InvalidArgument("ctrl has the wrong size");
  Lease lease(s.get(), n, nthread);
  if (!lease.error().empty()) return ffi::Error::Internal(lease.error());
  mjtNum* state = mjb_state(lease.batch().b);
  std::memcpy(state, raw.untyped_data(), raw.size_bytes());
  const int c0 = Component(m, mjSTATE_CTRL).first;
  const float* u = ctrl.typed_data();
  for (int64_t i = 0; i < n; ++i)
    for (int j = 0; j < m->nu; ++j) state[i * s->nstate + c0 + j] = u[i * m->nu + j];
  mjb_step(lease.batch().b, nullptr, 0, s->frame_skip, mjSTAGE_NONE);
  return WriteResults(s.get(), lease.batch(), n, rets);
}

ffi::Error ResetImpl(ffi::Buffer<ffi::F32> qpos, ffi::Buffer<ffi::F32> qvel, ffi::RemainingRets rets,
                     int64_t stepper, int64_t nthread) {
  std::shared_ptr<Stepper> s = Find(stepper);
  if (!s) return ffi::Error::InvalidArgument("native stepper is not registered in this process");
  const mjModel* m = s->model;
  if (qpos.element_count() % m->nq) return ffi::Error::InvalidArgument("qpos has the wrong size");
  const int64_t n = qpos.element_count() / m->nq;
  if (qvel.element_count() != static_cast<size_t>(n) * m->nv)
    return ffi::Error::InvalidArgument("qvel has the wrong size");
  Lease lease(s.get(), n, nthread);
  if (!lease.error().empty()) return ffi::Error::Internal(lease.error());
  mjBatch* b = lease.batch().b;
  mjb_reset(b, nullptr, 0, nullptr, mjSTAGE_NONE);  // the model's defaults (qpos0, zero warm start)
  mjtNum* state = mjb_state(b);
  const int q0 = Component(m, mjSTATE_QPOS).first, v0 = Component(m, mjSTATE_QVEL).first;
  const float* q = qpos.typed_data();
  const float* v = qvel.typed_data();
  for (int64_t i = 0; i < n; ++i) {
    mjtNum* row = state + i * s->nstate;
    for (int j = 0; j < m->nq; ++j) row[q0 + j] = q[i * m->nq + j];
    for (int j = 0; j < m->nv; ++j) row[v0 + j] = v[i * m->nv + j];
    mj_normalizeQuat(m, row + q0);  // as mjx.forward does to the reset's noisy quaternions
  }
  mjb_forward(b, nullptr, 0, mjSTAGE_ACC);
  return WriteResults(s.get(), lease.batch(), n, rets);
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(MppnNativeStep, StepImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingRets()
                                  .Attr<int64_t>("stepper")
                                  .Attr<int64_t>("nthread"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(MppnNativeReset, ResetImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingRets()
                                  .Attr<int64_t>("stepper")
                                  .Attr<int64_t>("nthread"));

extern "C" {

// Register a copy of model under id; fields is a comma-separated list of the returned fields,
// sizes their floats per member. An id already registered names the same content: it is counted
// again and keeps its stepper. Returns 0 and writes error on failure.
int mppn_native_register(int64_t id, const mjModel* model, int frame_skip, const char* fields, const int* sizes,
                         char* error, int error_sz) {
  {
    std::lock_guard<std::mutex> lock(g_mu);
    auto it = g_steppers.find(id);
    if (it != g_steppers.end()) {
      it->second.second += 1;
      return 1;
    }
  }
  auto s = std::make_shared<Stepper>();
  s->model = mj_copyModel(nullptr, model);
  if (!s->model) {
    std::snprintf(error, error_sz, "mj_copyModel failed");
    return 0;
  }
  s->frame_skip = frame_skip;
  s->nstate = mj_stateSize(s->model, kSpec);
  std::string all(fields);
  size_t start = 0, k = 0;
  while (!all.empty() && start <= all.size()) {
    size_t end = all.find(',', start);
    if (end == std::string::npos) end = all.size();
    s->fields.push_back(all.substr(start, end - start));
    s->sizes.push_back(sizes[k++]);
    start = end + 1;
  }
  std::lock_guard<std::mutex> lock(g_mu);
  auto inserted = g_steppers.emplace(id, std::make_pair(s, int64_t{1}));
  if (!inserted.second) inserted.first->second.second += 1;  // registered meanwhile: the same content
  return 1;
}

// Drop one registration of id; the last one forgets the stepper (calls still running keep their
// own reference to it).
void mppn_native_unregister(int64_t id) {
  std::lock_guard<std::mutex> lock(g_mu);
  auto it = g_steppers.find(id);
  if (it != g_steppers.end() && --it->second.second <= 0) g_steppers.erase(it);
}

}  // extern "C"
