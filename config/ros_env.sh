# Loopback-only ROS 2 environment for every test, demo and benchmark of this project.
# Source it (the Makefile does): DDS discovery stays on 127.0.0.1; see config/fastdds_loopback.xml.
_s4dr_cfg="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE="$_s4dr_cfg/fastdds_loopback.xml"
export ROS_DOMAIN_ID="${SUPER4DR_ROS_DOMAIN_ID:-77}"
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS FASTDDS_DEFAULT_PROFILES_FILE
unset _s4dr_cfg
