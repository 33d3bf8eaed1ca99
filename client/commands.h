// The server subcommands of the `iamri` command line. Each takes the arguments after its name
// and returns the exit code: 0 ok, 1 a call or some frames failed, 2 usage. Results go to
// stdout, problems (one clear line each) and progress to stderr.
#ifndef IAMRI_CLIENT_COMMANDS_H_
#define IAMRI_CLIENT_COMMANDS_H_

#include <string>
#include <vector>

namespace iamri::cli {

// `iamri template add|list|show|rm ...`
int RunTemplateCommand(const std::vector<std::string>& args);
// `iamri module add|list|show|rm ...`
int RunModuleCommand(const std::vector<std::string>& args);
// `iamri identify --server ... FRAME...` (the options already split off by main).
int RunServerIdentify(const std::vector<std::string>& args);
// `iamri health`
int RunHealth(const std::vector<std::string>& args);
// `iamri batch ... DIR|FILES...`
int RunBatch(const std::vector<std::string>& args);
// `iamri stream ... VIDEO|DEVICE`
int RunStream(const std::vector<std::string>& args);
// `iamri load ... FRAMES...`
int RunLoad(const std::vector<std::string>& args);

}  // namespace iamri::cli

#endif  // IAMRI_CLIENT_COMMANDS_H_
