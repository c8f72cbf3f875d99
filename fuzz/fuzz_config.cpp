// libFuzzer target: the path of an untrusted configuration, as dmpc-stability runs it: the
// JSON reader (with its default ReadLimits), model and controller construction for the three
// schemes with the file's solver settings, the stability certificate, the writer (what it
// writes must read back) and the float reader. An InvalidArgument (a named field) or a
// NumericalError is an answer; anything else (another exception, a crash, a sanitizer report,
// a timeout or running out of memory) is a finding.
#include <dmpc/dmpc.hpp>
#include <dmpc/io/config.hpp>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const dmpc::io::ReadLimits limits;
    const auto config = dmpc::io::parse_config_text(text, "fuzz input", limits);
    // What the writer makes of it reads back (else the round trip is a finding).
    try {
      (void)dmpc::io::parse_config(dmpc::io::config_to_json(config), limits);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "fuzz_config: the written configuration does not read back: %s\n",
                   e.what());
      std::abort();
    }
    dmpc::ControllerOptions<double> options;
    options.solver = config.solver;
    options.limits = limits.work;
    for (dmpc::Scheme s :
         {dmpc::Scheme::Centralized, dmpc::Scheme::Distributed, dmpc::Scheme::PlanningSet}) {
      const auto controller = dmpc::make_controller(config.model, config.tuning, s, options);
      (void)dmpc::check_stability(*controller);
    }
  } catch (const dmpc::InvalidArgument&) {
    // A named error: the expected answer to a bad configuration.
  } catch (const dmpc::NumericalError&) {
    // A model or tuning the method cannot serve (no stabilising DARE solution, say).
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fuzz_config: unexpected %s\n", e.what());
    std::abort();
  }
  // The float reader on the same text: the same kinds of answers.
  try {
    (void)dmpc::io::parse_config_text<float>(text, "fuzz input", dmpc::io::ReadLimits{});
  } catch (const dmpc::InvalidArgument&) {
    // A named error: the expected answer to a bad configuration.
  } catch (const dmpc::NumericalError&) {
    // A model or tuning the method cannot serve (no stabilising DARE solution, say).
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fuzz_config: unexpected %s\n", e.what());
    std::abort();
  }
  return 0;
}
