#include "rubble/read_file.hpp"

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <fmt/format.h>

namespace rubble {

std::string read_file(const std::string& path, const std::string& what, ErrorCode code) {
  auto refuse = [&](const std::string& reason) {
    throw Error(code, fmt::format("cannot read the {} {}: {}", what, path, reason), ErrorSubject{what, path, ""});
  };
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) refuse("it is a directory");
  std::ifstream in(path, std::ios::binary);
  if (!in) refuse(std::strerror(errno));
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) refuse("a read failed");
  return text.str();
}

}  // namespace rubble
