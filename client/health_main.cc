// iamri-health: `iamri health` alone (the same flags, output and exit status), for the container
// image's HEALTHCHECK. Linked --as-needed, it loads the client's libraries only, not the video
// input of `iamri stream` and `iamri load`, which a server image does not carry.
#include <string>
#include <vector>

#include "client/commands.h"

int main(int argc, char** argv) {
  return iamri::cli::RunHealth(std::vector<std::string>(argv + 1, argv + argc));
}
