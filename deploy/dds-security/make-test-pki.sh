#!/usr/bin/env bash
# Makes a test PKI for DDS Security (Cyclone's dds_security_auth, _ac and _crypto plugins) in DIR:
#   ca_cert.pem, ca_key.pem                 the identity and permissions CA
#   NAME_cert.pem, NAME_key.pem             identities ground, edge, sim and rogue, signed by the CA
#   governance.p7s                          every topic access-controlled and encrypted, no unauthenticated peers
#   NAME_permissions.p7s                    what each identity may publish and subscribe to (below)
#   intruder/                               a second, unrelated CA with an identity "intruder" that grants itself
#                                           everything: the same files, for --security DIR/intruder
# Only ground may publish zerog_policy. rogue holds a valid certificate of the same CA but may only read status
# and telemetry: it can publish nothing.
# Test material only: keys are unencrypted and live next to the certificates.
#   usage: deploy/dds-security/make-test-pki.sh DIR
set -euo pipefail
set -f  # no globbing: "*" is a topic expression

if [[ $# -ne 1 ]]; then
  echo "usage: $0 DIR" >&2
  exit 2
fi
dir=$1
mkdir -p "$dir"
# Certificates from 2020 to 2040 and permissions valid the same span: they must cover the machine's date.
days=7300
not_before=2020-01-01T00:00:00
not_after=2040-01-01T00:00:00
domains="<domains><id_range><min>0</min><max>230</max></id_range></domains>"

make_ca() {  # DIR NAME
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 -days $days \
    -keyout "$1/ca_key.pem" -out "$1/ca_cert.pem" -subj "/C=LU/O=zerog/CN=$2" 2>/dev/null
}

make_identity() {  # DIR NAME
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -sha256 \
    -keyout "$1/$2_key.pem" -out "$1/$2.csr" -subj "/C=LU/O=zerog/CN=$2" 2>/dev/null
  openssl x509 -req -in "$1/$2.csr" -CA "$1/ca_cert.pem" -CAkey "$1/ca_key.pem" -CAcreateserial -sha256 \
    -days $days -out "$1/$2_cert.pem" 2>/dev/null
  rm -f "$1/$2.csr"
}

sign() {  # DIR XML P7S
  openssl smime -sign -in "$1/$2" -text -out "$1/$3" -signer "$1/ca_cert.pem" -inkey "$1/ca_key.pem"
}

topics() {  # topic names -> <topics>...</topics>
  local out="<topics>"
  for t in "$@"; do out+="<topic>$t</topic>"; done
  echo "$out</topics>"
}

write_governance() {  # DIR
  cat >"$1/governance.xml" <<XML
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      $domains
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>NONE</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>false</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
XML
  sign "$1" governance.xml governance.p7s
}

write_permissions() {  # DIR NAME PUBLISH_TOPICS SUBSCRIBE_TOPICS (space-separated lists; "" for none)
  local publish="" subscribe=""
  # shellcheck disable=SC2086
  [[ -n $3 ]] && publish="<publish>$(topics $3)</publish>"
  # shellcheck disable=SC2086
  [[ -n $4 ]] && subscribe="<subscribe>$(topics $4)</subscribe>"
  cat >"$1/$2_permissions.xml" <<XML
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="$2">
      <subject_name>CN=$2,O=zerog,C=LU</subject_name>
      <validity><not_before>$not_before</not_before><not_after>$not_after</not_after></validity>
      <allow_rule>
        $domains
        $publish
        $subscribe
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
XML
  sign "$1" "$2_permissions.xml" "$2_permissions.p7s"
}

make_ca "$dir" zerog-test-ca
for name in ground edge sim rogue; do make_identity "$dir" $name; done
write_governance "$dir"
write_permissions "$dir" ground "zerog_policy" "zerog_policy_status zerog_telemetry zerog_valves"
write_permissions "$dir" edge "zerog_policy_status zerog_valves zerog_telemetry" "zerog_policy zerog_pose zerog_clock"
write_permissions "$dir" sim "zerog_pose zerog_clock" "zerog_valves"
# rogue may read what the ground reads about the platform, and publish nothing at all.
write_permissions "$dir" rogue "" "zerog_policy_status zerog_telemetry"

mkdir -p "$dir/intruder"
make_ca "$dir/intruder" intruder-ca
make_identity "$dir/intruder" intruder
write_governance "$dir/intruder"
write_permissions "$dir/intruder" intruder "*" "*"
echo "test PKI in $dir: CA, identities ground edge sim rogue, governance, permissions; intruder/ (another CA)"
