#pragma once
// SHA-256 (FIPS 180-4), incremental, for the artifact checksums of the wire contract
// (RunResult.artifact_sha256, ArtifactChunk.sha256: lower-case hex of the whole file).
//
// Self-contained (no OpenSSL dependency for one hash): the worker hashes what it uploads, the
// client and the worker verify what they download, and the server may link the same target
// (rubble_sha256) so that all three agree by construction.
#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace rubble {

class Sha256 {
 public:
  Sha256();
  void update(const void* data, std::size_t size);
  void update(std::string_view bytes) { update(bytes.data(), bytes.size()); }
  // The digest as 64 lower-case hex digits. The object is spent afterwards (reset() to reuse).
  std::string hex_digest();
  void reset();

 private:
  void compress(const std::uint8_t* block);

  std::array<std::uint32_t, 8> state_{};
  std::array<std::uint8_t, 64> buffer_{};
  std::size_t buffered_ = 0;     // bytes waiting in buffer_
  std::uint64_t total_bytes_ = 0;
};

// Hex digest of a byte string.
std::string sha256_hex(std::string_view bytes);
// Hex digest of a file's contents; throws rubble::Error(io) naming the path.
std::string sha256_file_hex(const std::string& path);

}  // namespace rubble
